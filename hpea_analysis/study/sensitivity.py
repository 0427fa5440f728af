"""Global sensitivity of a study's results to its factors: which factors move the ranking.

A study is a plain random sample of its factors (:mod:`hpea_analysis.study.plan`), not a
Saltelli or Morris design, so only *given-data* estimators apply. For each factor that varies
over the complete cases (plant parameters, scenario factors; a factor with one value is listed
as constant and excluded) and for each output

* the RMSE of each controller, and
* the margin RMSE(MPC3) - RMSE(other) [mm] for each other controller (negative: MPC3 better;
  what moves the margin moves the ranking),

two SALib measures are computed:

* ``S1``: the first-order (variance-based) index by RBD-FAST on the given sample (SALib
  ``SALib.analyze.rbd_fast``: the EASI estimator of Plischke 2010, which sorts the sample by the
  factor, with the bias correction of Tissot & Prieur 2012), with SALib's 95 % bootstrap
  interval (``S1 +- S1_conf``, 100 resamples of half the cases, seeded);
* ``pawn``: the PAWN index (SALib ``SALib.analyze.pawn``, Pianosi & Wagener 2018): the median
  over 10 slices of the factor of the Kolmogorov-Smirnov distance between the conditional and
  the unconditional distribution of the output; moment-independent, a cross-check of S1 (SALib
  gives no interval for it).

SALib's delta moment-independent measure (``SALib.analyze.delta``) would also take a given
sample, but on this machine it took 23 s per output for 1,000 cases with only 20 bootstrap
resamples (40 s for 100 cases with the default 100): too slow for a report that summarises
seven outputs each time.

Too few cases give no number: below :data:`MIN_CASES` complete cases the result says "not
enough cases: n = ... < ..." and holds no index. At :data:`MIN_CASES` = 200 and SALib's
``M = 10`` harmonics, RBD-FAST's bias term ``2M/N`` is 0.1 on the full sample and 0.2 on its
half-size bootstrap resamples; PAWN's slices hold 20 cases each. Deterministic: the bootstrap
generator of output ``j`` is ``numpy.random.default_rng(SeedSequence([seed, j]))``.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Mapping, Sequence

import numpy as np

from hpea_analysis.study.cases import case_factors, varying_factors

__all__ = ["sensitivity", "MIN_CASES", "RBD_HARMONICS", "RESAMPLES", "PAWN_SLICES", "METHOD",
           "CONSTANT_RTOL", "not_enough_text"]

#: Fewest complete cases a sensitivity is computed from (see the module docstring).
MIN_CASES = 200
#: RBD-FAST's interference parameter (SALib's default).
RBD_HARMONICS = 10
#: Bootstrap resamples of S1's interval (SALib's default).
RESAMPLES = 100
#: PAWN's conditioning slices (SALib's default).
PAWN_SLICES = 10
#: An output whose spread is at most this fraction of its magnitude is constant (round-off of a
#: difference of RMSEs, e.g. two controllers whose RMSEs differ by a constant); SALib would
#: return indices of noise for it.
CONSTANT_RTOL = 1e-9
#: What is computed, in one line (for the report and the JSON).
METHOD = ("first-order index S1 by RBD-FAST on the given sample (SALib rbd_fast: EASI, Plischke "
          "2010; bias-corrected, Tissot & Prieur 2012) with SALib's 95 % bootstrap interval; "
          "PAWN median KS index (SALib pawn, Pianosi & Wagener 2018) as a moment-independent "
          "cross-check without interval")


#: Factors that name a case rather than measure it (``scenario.member``: a matching-set index).
CATEGORICAL_FACTORS = ("scenario.member",)

def not_enough_text(n: int, minimum: int = MIN_CASES) -> str:
    """The one line said instead of a number from too little data."""
    return f"not enough cases: n = {n} < {minimum} (complete cases needed for a sensitivity)"


def _outputs(controllers: Sequence[str]) -> list[dict[str, Any]]:
    outs = [{"output": f"rmse_mm.{c}", "kind": "rmse", "controller": c, "other": None,
             "label": f"RMSE {c} [mm]"} for c in controllers]
    if "mpc3" in controllers:
        outs += [{"output": f"margin_mm.mpc3-{o}", "kind": "margin", "controller": "mpc3", "other": o,
                  "label": f"RMSE(mpc3) - RMSE({o}) [mm]"} for o in controllers if o != "mpc3"]
    return outs


def _value(case: Mapping[str, dict], out: Mapping[str, Any]) -> float:
    a = case[out["controller"]]["row"].get("rmse_mm")
    if out["kind"] == "margin":
        b = case[out["other"]]["row"].get("rmse_mm")
        return float(a) - float(b) if isinstance(a, (int, float)) and isinstance(b, (int, float)) else math.nan
    return float(a) if isinstance(a, (int, float)) else math.nan


def sensitivity(cases: Mapping[int, Mapping[str, dict]], controllers: Sequence[str], seed: int,
                min_cases: int = MIN_CASES) -> dict[str, Any]:
    """The sensitivity of each controller's RMSE and of MPC3's margins to the varying factors.

    Parameters
    ----------
    cases : mapping
        The complete cases, ``{case: {controller: stored row}}``
        (:func:`hpea_analysis.study.cases.complete_cases`).
    controllers : sequence of str
    seed : int
        The study seed (the bootstrap generators derive from it).
    min_cases : int
        Fewest cases for a number (default :data:`MIN_CASES`).

    Returns
    -------
    dict
        ``method``, ``cases``, ``min_cases``, ``enough``, ``note`` (the "not enough cases" line
        or ""), ``factors`` (varying), ``constant_factors`` (excluded), ``outputs``: per output
        its ``output``, ``label``, ``kind``, ``cases`` used, ``dropped_nonfinite``, ``note`` and
        ``indices`` sorted by S1 (largest first): ``factor``, ``S1``, ``S1_conf``, ``S1_ci95``,
        ``S1_excludes_zero``, ``pawn_median``.
    """
    from SALib.analyze import pawn, rbd_fast

    ctrls = list(controllers)
    varying, constant = varying_factors(cases)
    # a matching-set member is an index (a trajectory's name), not a quantity: no sensitivity to it
    varying = [f for f in varying if f not in CATEGORICAL_FACTORS]
    n = len(cases)
    res: dict[str, Any] = {"method": METHOD, "cases": n, "min_cases": min_cases, "enough": False,
                           "note": "", "factors": varying, "constant_factors": constant, "seed": seed,
                           "harmonics": RBD_HARMONICS, "resamples": RESAMPLES, "pawn_slices": PAWN_SLICES,
                           "outputs": []}
    if n < min_cases:
        res["note"] = not_enough_text(n, min_cases)
        return res
    if not varying:
        res["note"] = "no factor varies over the cases: nothing to attribute"
        return res
    res["enough"] = True
    order = list(cases)
    X_all = np.array([[case_factors(cases[i])[f] for f in varying] for i in order], dtype=float)
    problem = {"num_vars": len(varying), "names": list(varying),
               "bounds": [[float(np.min(X_all[:, j])), float(np.max(X_all[:, j]))] for j in range(len(varying))]}
    for j, out in enumerate(_outputs(ctrls)):
        Y = np.array([_value(cases[i], out) for i in order], dtype=float)
        keep = np.isfinite(Y) & np.all(np.isfinite(X_all), axis=1)
        rec = {**out, "cases": int(keep.sum()), "dropped_nonfinite": int((~keep).sum()), "note": "",
               "indices": []}
        res["outputs"].append(rec)
        X, Y = X_all[keep], Y[keep]
        if X.shape[0] < min_cases:
            rec["note"] = not_enough_text(int(X.shape[0]), min_cases)
            continue
        if np.ptp(Y) <= CONSTANT_RTOL * max(1.0, float(np.max(np.abs(Y)))):
            rec["note"] = (f"the output is constant over the cases (spread {np.ptp(Y):.2g} mm, "
                           "round-off): nothing to attribute")
            continue
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), j]))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            s1 = rbd_fast.analyze(problem, X, Y, M=RBD_HARMONICS, num_resamples=RESAMPLES,
                                  conf_level=0.95, seed=rng)
            pw = pawn.analyze(problem, X, Y, S=PAWN_SLICES)
        if caught:  # counted and shown, never swallowed
            rec["note"] = "; ".join(sorted({f"SALib warning: {w.message}" for w in caught}))
        idx = []
        for k, f in enumerate(varying):
            s, c = float(s1["S1"][k]), float(s1["S1_conf"][k])
            idx.append({"factor": f, "S1": s, "S1_conf": c, "S1_ci95": [s - c, s + c],
                        "S1_excludes_zero": bool(s - c > 0), "pawn_median": float(pw["median"][k])})
        rec["indices"] = sorted(idx, key=lambda d: (-d["S1"] if math.isfinite(d["S1"]) else math.inf, d["factor"]))
    return res
