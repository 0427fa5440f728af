"""How figures are printed, shared by verification and the report.

A bottom module (it imports only numpy): :func:`fmt_figure` is the number format of the
report's tables and of ``hpea verify``. JSON is cleaned and written by
:mod:`hpea_analysis.files` only (:func:`~hpea_analysis.files.json_clean`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fmt_figure"]


def fmt_figure(v, missing: str | None = None) -> str:
    """A figure as the report tables and ``hpea bench`` print it: 4 significant digits in
    [1e-3, 1e6), else scientific with 3 decimals; ``"0"`` for zero; lists element by element.
    With ``missing`` (e.g. ``"n/a"``), None and a non-finite figure print as that text."""
    if missing is not None and (v is None or (isinstance(v, (float, np.floating)) and not math.isfinite(v))):
        return missing
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            return str(v)
        if v == 0:
            return "0"
        a = abs(v)
        return f"{v:.4g}" if 1e-3 <= a < 1e6 else f"{v:.3e}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(fmt_figure(x, missing) for x in v) + "]"
    return str(v)

