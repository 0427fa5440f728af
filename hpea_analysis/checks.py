"""The result record of one verification check (a row of VERIFICATION.md), and its verdict.

Every module that measures a check returns :class:`CheckResult`; the report's
verification table and ``reports/verification.json`` are built from these records.
:class:`Verdict` is what a record (and a row) finally is, once the expected findings
(``hpea_analysis/data/findings.toml``, V31) are applied to it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["CheckResult", "Verdict"]


class Verdict(str, enum.Enum):
    """The three verdicts of a check (V31).

    ``PASS``: the figure meets the threshold. ``FINDING``: it does not, and that is a
    documented, expected property of the paper whose figure lies in its accepted band
    (``hpea_analysis/data/findings.toml``). ``FAIL``: anything else, including a finding that
    no longer reproduces (the check passes) or whose figure left its band (strict, like a
    strict xfail). Only ``FAIL`` makes ``hpea verify`` exit non-zero.
    """

    PASS = "pass"
    FINDING = "finding"
    FAIL = "fail"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class CheckResult:
    """One measured verification check.

    Parameters
    ----------
    id : str
        VERIFICATION.md row, e.g. ``"V15"``.
    what : str
        What was checked, in a few words.
    figure : float
        The measured figure (the worst case over everything checked).
    threshold : str
        The pass condition as text, e.g. ``"<= 1e-6 relative"``.
    passed : bool
        Whether the figure meets the threshold.
    test : str
        The pytest node that backs the check, e.g. ``"tests/test_plant.py::test_mass_balance"``.
    own_threshold : bool
        True where the threshold is our engineering choice ((*) in VERIFICATION.md).
    details : dict
        Further numbers (JSON-serializable).
    """

    id: str
    what: str
    figure: float
    threshold: str
    passed: bool
    test: str
    own_threshold: bool = False
    details: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["figure"] = _finite_or_str(self.figure)
        d["passed"] = bool(self.passed)
        return d


def _finite_or_str(x):
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return str(x)
    return xf if math.isfinite(xf) else str(xf)
