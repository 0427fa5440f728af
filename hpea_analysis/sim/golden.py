"""Golden closed-loop runs (V23): the short scenario, where the files live, the comparison.

The files are written by ``tests/make_golden.py`` (``make golden``) and checked by
``tests/test_golden.py`` and the verification.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hpea_analysis.sim.result import ClosedLoopResult
from hpea_analysis.sim.scenarios import Scenario, Segment

__all__ = ["GOLDEN_SIGNALS", "GOLDEN_DIR", "golden_scenario", "golden_compare"]


#: Signals stored in a golden file (per plant step) and compared by :func:`golden_compare`.
GOLDEN_SIGNALS = ("x_p", "v", "P_A", "P_B", "F_p", "F_e", "u_v", "F_pd")
GOLDEN_DIR = Path(__file__).resolve().parents[1] / "data" / "golden"


def golden_scenario() -> Scenario:
    """The short reference of the golden runs (V23): rest, a 20 mm step, a 2 Hz sine; 0.6 s."""
    return Scenario((Segment("hold", 0.05, label="rest"), Segment("step", 0.3, to=0.02, label="step"),
                     Segment("sine", 0.25, amplitude=0.015, frequency=2.0, label="sine 2 Hz")),
                    0.0, "golden", "short closed-loop regression run (V23)")


def golden_compare(result: ClosedLoopResult, data: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Compare a run with a stored golden file.

    ``data`` holds each signal of :data:`GOLDEN_SIGNALS` and its absolute tolerance
    ``tol_<signal>`` (written by ``tests/make_golden.py`` from the measured solver-accuracy
    spread). Returns per signal the largest deviation, the tolerance and their ratio, and
    ``passed`` (every ratio <= 1 and the lengths equal)."""
    out: dict[str, Any] = {"signals": {}, "passed": True}
    for name in GOLDEN_SIGNALS:
        ref = np.asarray(data[name], dtype=float)
        got = np.asarray(getattr(result, name), dtype=float)
        tol = float(np.asarray(data[f"tol_{name}"]))
        if ref.shape != got.shape:
            out["signals"][name] = {"max_abs_diff": float("inf"), "tol": tol, "ratio": float("inf"),
                                    "shape": [list(ref.shape), list(got.shape)]}
            out["passed"] = False
            continue
        both_nan = np.isnan(ref) & np.isnan(got)
        diff = np.where(both_nan, 0.0, np.abs(ref - got))
        dmax = float(np.max(diff)) if diff.size else 0.0
        if not np.isfinite(dmax):
            dmax = float("inf")
        ratio = dmax / tol if tol > 0 else (0.0 if dmax == 0 else float("inf"))
        out["signals"][name] = {"max_abs_diff": dmax, "tol": tol, "ratio": ratio}
        if not ratio <= 1.0:
            out["passed"] = False
    out["worst_ratio"] = max(v["ratio"] for v in out["signals"].values())
    return out
