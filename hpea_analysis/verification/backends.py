"""V25: the two QP backends (PIQP, DAQP) behind one guard, compared on the same QPs.

Both backends solve the same condensed QP of an MPC (same data, same guard, same certificate,
:class:`hpea_analysis.control.qp.GuardedQP`); this module compares their first inputs and their
verdicts (certified-solved or refused).

The certified tolerance. For a strongly convex QP (``lambda_min(H) > 0``) and a feasible answer
``z`` with multipliers whose stationarity residual (infinity norm) is ``dual_abs`` and whose
duality gap is ``gap_abs`` (our certificate, :func:`hpea_analysis.control.qp.kkt_residuals`),
weak duality gives ``f(z) - f(z*) <= gap_abs + n dual_abs^2 / (2 lambda_min)`` (``|r|_2^2 <= n
|r|_inf^2``) and strong convexity gives ``lambda_min / 2 |z - z*|^2 <= f(z) - f(z*)``, so

    e(z) = sqrt(2 (gap_abs + n dual_abs^2 / (2 lambda_min)) / lambda_min)

bounds the answer's distance to the optimum (scaled QP units, fractions of each input's scale),
and two certified answers' first inputs agree within ``e(a) + e(b)`` (:func:`certified_error`).
The guard's bound tolerance (1e-6 of a range) is left out of the feasibility assumption; the
tests measure how far inside the bound the agreement stays (tests/test_backends.py).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from hpea_analysis.checks import CheckResult
from hpea_analysis.constants import BACKENDS, MPC_NAMES
from hpea_analysis.control.mpc import build_mpc
from hpea_analysis.control.settings import default_settings_for
from hpea_analysis.params import TABLE1, Params
from hpea_analysis.verification.draws import draw_sample, model_data
from hpea_analysis.verification.registry import REGISTRY_BY_ID

__all__ = ["BackendComparison", "certified_error", "backend_pair", "compare_backends", "formulation_pair",
           "measure_formulations",
           "measure_backends"]


def certified_error(mpc, sol) -> float:
    """``e(answer)`` of the module docstring: a bound on the distance of a certified answer to
    the QP's optimum [scaled QP units]. ``sol`` is a :class:`~hpea_analysis.control.qp.QPSolution`
    (``MPCSolution.qp``) whose certificate was computed (``sol.kkt``)."""
    k = sol.kkt
    lmin = float(mpc.hessian_eigenvalues[0])
    return math.sqrt(2.0 * (k.gap_abs + mpc.qp.n * k.dual_abs ** 2 / (2.0 * lmin)) / lmin)


@dataclass(frozen=True)
class BackendComparison:
    """One QP solved by both backends.

    Parameters
    ----------
    piqp_status, daqp_status : str
        Each backend's status through the guard (``"solved"`` only when certified).
    first_input_diff : float
        Largest difference of the first inputs [scaled QP units]; NaN when either refused.
    certified_tol : float
        ``e(piqp) + e(daqp)`` [scaled QP units]; NaN when either refused.
    """

    piqp_status: str
    daqp_status: str
    first_input_diff: float
    certified_tol: float

    @property
    def both_solved(self) -> bool:
        return self.piqp_status == "solved" and self.daqp_status == "solved"

    @property
    def same_verdict(self) -> bool:
        return (self.piqp_status == "solved") == (self.daqp_status == "solved")

    @property
    def agree(self) -> bool:
        """Both certified and their first inputs within the certified tolerance."""
        return self.both_solved and self.first_input_diff <= self.certified_tol

    @property
    def ratio(self) -> float:
        """``first_input_diff / certified_tol`` (<= 1: within tolerance); NaN if either refused."""
        if not self.both_solved:
            return math.nan
        return self.first_input_diff / self.certified_tol if self.certified_tol > 0 else (
            0.0 if self.first_input_diff == 0 else math.inf)


def backend_pair(name: str, params: Params = TABLE1, settings=None):
    """``{backend: MPC}``: MPC ``name`` built once per backend of :data:`BACKENDS`, with the
    same user settings (Table 1 by default) except ``backend``."""
    s = default_settings_for(name) if settings is None else settings
    return {b: build_mpc(name, params, settings=s.replace(backend=b)) for b in BACKENDS}


def compare_backends(pair: dict, x, r_stack, u_prev):
    """Solve one QP (model coordinates, ``MPC.solve_qp``) on both controllers of ``pair`` (two
    entries: the backends ``{"piqp": ..., "daqp": ...}``, or two formulations); the first entry's
    status is ``piqp_status`` of the comparison, the second's ``daqp_status``.

    Returns
    -------
    (BackendComparison, dict)
        The comparison and ``{backend: MPCSolution}``.
    """
    sols = {b: m.solve_qp(x, r_stack, u_prev) for b, m in pair.items()}
    ka, kb = tuple(pair)  # e.g. "piqp", "daqp"; or two formulations on one backend
    a, b = sols[ka], sols[kb]
    nu = pair[ka].qp.nu
    if a.ok and b.ok:
        diff = float(np.max(np.abs(a.z[:nu] - b.z[:nu])))
        tol = certified_error(pair[ka], a.qp) + certified_error(pair[kb], b.qp)
    else:
        diff = tol = math.nan
    return BackendComparison(a.status, b.status, diff, tol), sols


def formulation_pair(name: str, params: Params = TABLE1) -> dict:
    """``{"condensed": MPC, "sparse": MPC}``: Table 1 settings except ``formulation``."""
    return {f: build_mpc(name, params, formulation=f) for f in ("condensed", "sparse")}


def _pairs_agreement(p: Params, quick: bool, seed: int, make_pair) -> tuple[dict, float, bool, int]:
    """Per MPC, the two controllers of ``make_pair(name, p)`` on the same seeded envelope samples
    (``draw_sample``, half of them near the bounds): verdicts, refusals by status (keyed by each
    entry's label), first-input differences against the certified tolerance. Returns the details,
    the largest ratio, whether every verdict agreed and every pair agreed, and the sample count."""
    rng = np.random.default_rng(seed)
    n = 40 if quick else 400
    det, worst, ok = {}, 0.0, True
    for name in MPC_NAMES:
        pair = make_pair(name, p)
        first, second = tuple(pair)
        comps = []
        for i in range(n):
            obs, u_prev = draw_sample(rng, pair[first], p, near_bounds=bool(i % 2))
            comps.append(compare_backends(pair, *model_data(pair[first], obs, u_prev))[0])
        ratios = [c.ratio for c in comps if c.both_solved]
        mismatch = sum(not c.same_verdict for c in comps)
        det[name] = {
            "samples": n, "both_solved": len(ratios), "verdict_mismatches": mismatch,
            f"{first}_refused": dict(Counter(c.piqp_status for c in comps if c.piqp_status != "solved")),
            f"{second}_refused": dict(Counter(c.daqp_status for c in comps if c.daqp_status != "solved")),
            "max_first_input_diff": max((c.first_input_diff for c in comps if c.both_solved), default=0.0),
            "max_ratio_to_certified_tol": max(ratios, default=0.0),
            "outside_tolerance": sum(not c.agree for c in comps if c.both_solved),
        }
        worst = max(worst, det[name]["max_ratio_to_certified_tol"])
        ok &= mismatch == 0 and det[name]["outside_tolerance"] == 0
    return det, worst, bool(ok), n


def measure_formulations(p: Params = TABLE1, quick: bool = True, seed: int = 33) -> list[CheckResult]:
    """V33: the condensed and the sparse form of each MPC on the same seeded envelope samples
    (:func:`_pairs_agreement`). The figure is the largest ratio of the first-input difference to
    the certified tolerance over the samples both certified (<= 1 passes); the row passes when,
    in addition, the verdicts agree on every sample."""
    det, worst, ok, _ = _pairs_agreement(p, quick, seed, formulation_pair)
    spec = REGISTRY_BY_ID["V33"]
    return [CheckResult("V33", "Formulations agree: largest first-input difference / certified tolerance",
                        worst, spec.threshold, ok, spec.tests[0], details=det)]


def measure_backends(p: Params = TABLE1, quick: bool = True, seed: int = 25) -> list[CheckResult]:
    """V25: both backends' verdicts and first inputs per MPC on seeded envelope samples
    (:func:`_pairs_agreement`). The figure is the largest ratio of the first-input difference to
    the certified tolerance over the samples both certified (<= 1 passes); the row passes when,
    in addition, the verdicts agree on every sample. DAQP's refusals are counted by status in
    the details (never applied: a refused answer is a fallback in the loop)."""
    det, worst, ok, n = _pairs_agreement(p, quick, seed, backend_pair)
    refused = ", ".join(f"{k.upper()} DAQP refused {sum(d['daqp_refused'].values())}/{n}"
                        for k, d in det.items() if d["daqp_refused"])
    spec = REGISTRY_BY_ID["V25"]
    return [CheckResult("V25", "Backends agree: largest first-input difference / certified tolerance"
                        + (f" ({refused})" if refused else ""), worst, spec.threshold, ok,
                        spec.tests[0], details=det)]
