"""The QP backends behind our guard compared on every replayed sample (the goals: zero
certificate failures, zero bound violations, first inputs agreeing within the certified
tolerance on every replayed sample).

Untimed. Every replayed closed-loop QP (``theta`` of :func:`~hpea_analysis.bench.peers.qp_thetas`)
is solved by the MPC built once per backend of :data:`~hpea_analysis.constants.BACKENDS`
(:func:`~hpea_analysis.verification.backends.backend_pair`, Table 1 settings except the backend)
and compared by :func:`~hpea_analysis.verification.backends.compare_backends`: both verdicts,
the first-input difference and the certified tolerance ``e(a) + e(b)`` of the two answers (the
bound on each answer's distance to the optimum that its own certificate proves; derivation in
:mod:`hpea_analysis.verification.backends`). The timed replays cannot give this figure: a
command carries no certificate residuals.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hpea_analysis.bench.peers import qp_cost_and_violation
from hpea_analysis.constants import BACKENDS
from hpea_analysis.params import Params
from hpea_analysis.tolerances import BOUND_TOL
from hpea_analysis.verification.backends import backend_pair, compare_backends

__all__ = ["backend_agreement"]


def backend_agreement(name: str, params: Params, thetas: np.ndarray) -> dict[str, Any]:
    """Every backend on every ``theta`` of MPC ``name``; counts, never a silent skip.

    Returns
    -------
    dict
        ``samples``; per backend ``refused`` (statuses other than certified-solved, by status)
        and ``bound_excess_max`` / ``bound_violations`` (answers whose excess beyond a variable or
        row bound of the QP exceeds :data:`~hpea_analysis.tolerances.BOUND_TOL`, scaled units);
        ``both_certified``; ``disagreements``: samples where the first inputs are *not* shown to
        agree (a backend refused, or the difference exceeds the certified tolerance);
        ``outside_tolerance`` (both certified, difference beyond it); the largest difference and
        the largest ratio of difference to tolerance over the samples both certified.
    """
    pair = backend_pair(name, params)
    q = pair[BACKENDS[0]].qp
    nx, nr = q.nx, q.N * q.ny
    refused: dict[str, dict[str, int]] = {b: {} for b in pair}
    excess = {b: 0.0 for b in pair}
    viol = {b: 0 for b in pair}
    both = outside = 0
    worst_diff, worst_ratio = 0.0, 0.0
    for th in thetas:
        comp, sols = compare_backends(pair, th[:nx], th[nx:nx + nr], th[nx + nr:])
        for b, s in sols.items():
            if not s.ok:
                refused[b][s.status] = refused[b].get(s.status, 0) + 1
                continue
            _, v = qp_cost_and_violation(q, th, np.asarray(s.z, float))
            excess[b] = max(excess[b], v)
            viol[b] += int(v > BOUND_TOL)
        if comp.both_solved:
            both += 1
            worst_diff = max(worst_diff, comp.first_input_diff)
            r = comp.ratio
            worst_ratio = max(worst_ratio, r if math.isfinite(r) else math.inf)
            outside += int(not comp.agree)
    n = int(len(thetas))
    return {"samples": n, "backends": list(pair), "both_certified": both,
            "refused": {b: dict(sorted(v.items())) for b, v in refused.items()},
            "refused_total": sum(sum(v.values()) for v in refused.values()),
            "bound_excess_max": excess, "bound_violations": viol,
            "bound_violations_total": sum(viol.values()),
            "outside_tolerance": outside, "disagreements": (n - both) + outside,
            "max_first_input_diff": worst_diff, "max_ratio_to_certified_tol": worst_ratio,
            "bound_tol": BOUND_TOL}
