"""How figures are printed and cleaned for JSON, shared by verification and the report.

A bottom module (it imports only numpy): :func:`fmt_figure` is the number format of the
report's tables and of ``hpea verify``; :func:`jsonable` turns numpy scalars, arrays, paths
and objects with ``to_json()`` into plain JSON values (non-finite floats as strings, so the
JSON can be written with ``allow_nan=False``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["fmt_figure", "jsonable"]


def fmt_figure(v) -> str:
    """A figure as the report tables print it: 4 significant digits in [1e-3, 1e6), else
    scientific with 3 decimals; ``"0"`` for zero; lists element by element."""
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
        return "[" + ", ".join(fmt_figure(x) for x in v) + "]"
    return str(v)


def jsonable(obj):
    """``obj`` with every value JSON can hold: dict keys as strings, tuples as lists, numpy
    scalars and arrays as Python values, non-finite floats as ``"nan"``/``"inf"``/``"-inf"``,
    paths as strings, objects with ``to_json()`` by their JSON."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "to_json"):
        return jsonable(obj.to_json())
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else str(f)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj
