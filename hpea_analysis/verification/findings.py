"""Expected findings about the paper as data (V31): ``hpea_analysis/data/findings.toml``.

A finding is a check that fails because of the paper's own design or printed constants (for
example V3: MPC1's law, built on Table 1's valve gain, is unstable on the plant). Each entry
of the file names the check record it matches, the paper's equation or table, the measured
figure, the accepted band ``[lo, hi]`` of that figure and why. :func:`load_findings` reads and
validates the file; a bad file is one :class:`FindingsError` line (``hpea: error: ...``, exit
2). The verdicts that use the findings are computed in
:mod:`~hpea_analysis.verification.verdicts`.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from hpea_analysis.params import HPEAInputError
from hpea_analysis.verification.registry import REGISTRY_BY_ID

__all__ = ["Finding", "FindingsError", "FINDINGS_RESOURCE", "FINDINGS_ROW", "load_findings",
           "default_findings", "findings_from_mapping"]

#: The shipped findings file, inside the package (``hpea_analysis/data/findings.toml``).
FINDINGS_RESOURCE = ("hpea_analysis", "data/findings.toml")
#: The verification row that judges the findings themselves (it cannot hold a finding).
FINDINGS_ROW = "V31"

_KEYS = ("id", "equation", "figure", "band", "unit", "why")
_ID_RE = re.compile(r"^(V\d+)(-[A-Za-z0-9_.]+)?$")


class FindingsError(HPEAInputError):
    """The findings file is missing, not TOML, or an entry is invalid (the message names it)."""


@dataclass(frozen=True)
class Finding:
    """One expected finding about the paper.

    Parameters
    ----------
    id : str
        The :class:`~hpea_analysis.checks.CheckResult` id it matches, e.g. ``"V3"`` or
        ``"V16-T1"`` (a sub-record shown with its row).
    equation : str
        The paper's equation(s) or table the finding is about, e.g. ``"Table 1, eq. (7)"``.
    figure : str
        Which measured quantity the band is for (the record's figure), in words.
    lo, hi : float
        The accepted band of the figure [unit], ``lo <= hi``, both finite.
    unit : str
        Unit of the figure and of the band.
    why : str
        Why the check fails on the paper's design (one or two sentences citing the paper).
    """

    id: str
    equation: str
    figure: str
    lo: float
    hi: float
    unit: str
    why: str

    @property
    def row(self) -> str:
        """The verification row (``"V16"`` for ``"V16-T1"``)."""
        return _ID_RE.match(self.id).group(1)

    def band_text(self) -> str:
        return f"[{self.lo:g}, {self.hi:g}] {self.unit}"

    def contains(self, x: float) -> bool:
        return self.lo <= x <= self.hi

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "equation": self.equation, "figure": self.figure,
                "band": [self.lo, self.hi], "unit": self.unit, "why": self.why}


def findings_from_mapping(data: dict, where: str) -> tuple[Finding, ...]:
    """Validated findings from a parsed TOML document (``[[finding]]`` tables).

    ``where`` names the file in error messages. Raises :class:`FindingsError` naming the entry
    and the field on the first problem.
    """
    if not isinstance(data, dict) or set(data) - {"finding"}:
        extra = sorted(set(data) - {"finding"}) if isinstance(data, dict) else []
        raise FindingsError(f"{where}: unknown top-level key(s) {extra}; expected [[finding]] tables only")
    entries = data.get("finding", [])
    if not isinstance(entries, list):
        raise FindingsError(f"{where}: 'finding' must be an array of tables ([[finding]])")
    out: list[Finding] = []
    seen: set[str] = set()
    for i, e in enumerate(entries, start=1):
        name = f"{where}: finding {i}" + (f" ({e.get('id')!r})" if isinstance(e, dict) and "id" in e else "")
        if not isinstance(e, dict):
            raise FindingsError(f"{name}: must be a table")
        missing = [k for k in _KEYS if k not in e]
        if missing:
            raise FindingsError(f"{name}: missing field(s) {', '.join(missing)}")
        unknown = sorted(set(e) - set(_KEYS))
        if unknown:
            raise FindingsError(f"{name}: unknown field(s) {', '.join(unknown)}")
        for k in ("id", "equation", "figure", "unit", "why"):
            if not isinstance(e[k], str) or not e[k].strip():
                raise FindingsError(f"{name}: field {k!r} must be a non-empty string, got {e[k]!r}")
        m = _ID_RE.match(e["id"])
        if not m or m.group(1) not in REGISTRY_BY_ID:
            raise FindingsError(f"{name}: id {e['id']!r} matches no VERIFICATION.md row")
        if m.group(1) == FINDINGS_ROW:
            raise FindingsError(f"{name}: {FINDINGS_ROW} judges the findings and cannot hold one")
        if e["id"] in seen:
            raise FindingsError(f"{name}: duplicate id {e['id']!r}")
        seen.add(e["id"])
        band = e["band"]
        if (not isinstance(band, list) or len(band) != 2
                or not all(isinstance(b, (int, float)) and not isinstance(b, bool) for b in band)):
            raise FindingsError(f"{name}: field 'band' must be [lo, hi] (two numbers), got {band!r}")
        lo, hi = float(band[0]), float(band[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise FindingsError(f"{name}: field 'band' must be finite, got {band!r}")
        if lo > hi:
            raise FindingsError(f"{name}: field 'band' has lo > hi: {band!r}")
        out.append(Finding(e["id"], e["equation"], e["figure"], lo, hi, e["unit"], e["why"]))
    return tuple(out)


def load_findings(path: str | Path | None = None) -> tuple[Finding, ...]:
    """The findings of ``path``, or of the shipped file when ``path`` is None.

    Raises
    ------
    FindingsError
        One line naming the file and the problem (not found, not TOML, a bad entry).
    """
    if path is None:
        pkg, rel = FINDINGS_RESOURCE
        res = resources.files(pkg).joinpath(rel)
        where, text = f"findings file {rel}", res.read_text(encoding="utf-8")
    else:
        path = Path(path)
        where = f"findings file {str(path)!r}"
        try:
            text = path.read_text(encoding="utf-8-sig")
        except FileNotFoundError:
            raise FindingsError(f"{where}: not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise FindingsError(f"{where}: cannot be read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FindingsError(f"{where}: not valid TOML: {exc}") from None
    return findings_from_mapping(data, where)


_DEFAULT: tuple[Finding, ...] | None = None


def default_findings() -> tuple[Finding, ...]:
    """The shipped findings (read once)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_findings(None)
    return _DEFAULT
