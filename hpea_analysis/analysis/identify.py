"""The paper's trajectory identified from its published figures.

The linear controller (26)-(27) has no free settings (Table 1 gives every gain), so its three
Table 2 figures (:data:`~hpea_analysis.analysis.metrics.PAPER_TABLE2` ``["linear"]``: RMSE,
mean |F_p|, mean |F_e|) and Section 4's "multiple saturations of the valve commands and
electric actuator force (at 1 and 30 N)" are measurements of the reference trajectory. This
module searches the family of :mod:`hpea_analysis.sim.family` for the members whose
linear-controller run reproduces them; nothing about the plant or the controllers is fitted.

Method: a scrambled Sobol screening of the family's unit cube (``scipy.stats.qmc.Sobol``,
seeded), then ``scipy.optimize.least_squares`` (trust-region reflective, inside the bounds)
from the best, mutually distant screened points. Every run made on the way is kept; the
*matching set* is every run whose three figures lie within :data:`TOL_REL` of the paper's and
that shows at least :data:`MIN_SATURATION_EVENTS` valve and F_e saturation events.

Tolerance, :data:`TOL_REL` = 5 %: the paper prints its figures to 3-4 digits (rounding is
below 0.1 %), but its averaging convention (which samples, whether the initial rest counts),
its integration step and the details of its valve and friction models are not published, and
our own reproduction of Table 2 on fixed trajectories differs from step-size and convention
choices by a few percent; a match tighter than 5 % would be fitting those unknowns, not the
trajectory.

Admissibility ("The physical limit"): a trajectory on which no controller can reach the
paper's MPC figures cannot be the paper's. With ``admissible=True`` :func:`identify` also asks
for a certified lower bound (:func:`hpea_analysis.analysis.limits.lower_bound`) on the RMSE any
controller can reach of at most every published MPC RMSE (44.7, 29.9, 23.9 mm: at most
:data:`ADMISSIBLE_RMSE_MM`). The MPC figures are constraints, never targets: nothing about the
MPCs is fitted. Every run of the search also computes a cheap *screening* bound (the same
relaxation on a :data:`SCREEN_DT_S` grid without the optional tightenings); the least-squares
residuals get one more entry, the screening bound's excess over :data:`SCREEN_TARGET_MM`
(a penalty, zero when below); the candidates (linear match and screening bound <= the limit)
are then confirmed with the certified bound on the plant grid, and the *admissible set* is the
confirmed ones.

The closed loop is called in exactly one place, :func:`_run_controller`. The files it writes,
the shipped ones it reads and the command ``hpea identify`` are
:mod:`hpea_analysis.analysis.identified_files`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from hpea_analysis.analysis import metrics
from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.parallel import process_map
from hpea_analysis.params import TABLE1, Params
from hpea_analysis.sim.family import TrajectoryFamily, family_scenario

__all__ = [
    "TOL_REL",
    "ADMISSIBLE_RMSE_MM",
    "SCREEN_DT_S",
    "SCREEN_TARGET_MM",
    "screen_bound_mm",
    "certified_bound",
    "is_admissible",
    "MIN_SATURATION_EVENTS",
    "PINNED_REL_SPAN",
    "FIGURE_KEYS",
    "CONTROLLERS",
    "PAPER_RANKING",
    "Evaluation",
    "IdentifyResult",
    "Table2Result",
    "paper_target",
    "linear_figures",
    "residuals",
    "is_match",
    "identify",
    "identifiability",
    "table2_on_identified",
]

#: Relative tolerance on each of the three linear figures (see the module docstring).
TOL_REL = 0.05
#: "Multiple saturations" (Section 4): at least this many separate saturation events each of a
#: valve command at 1 and of |F_e| at F_e_max in the linear run.
MIN_SATURATION_EVENTS = 2
#: A parameter is "pinned" when the matching set spans at most this fraction of its interval.
PINNED_REL_SPAN = 0.25
#: Finite-difference step of least_squares in unit coordinates (2 % of each interval): large
#: against the 0.5 ms sampling of the durations (a smaller step sees a staircase).
DIFF_STEP = 0.02
#: Default linear runs per least-squares start, in Jacobians (d + 1 runs each): the default
#: number of starts is the descent budget over this many Jacobians, so a larger budget buys
#: more independent descents rather than longer ones (four long descents cluster the set).
JACOBIANS_PER_START = 8
#: Admissibility: the certified lower bound on any controller's RMSE must not exceed any
#: published MPC RMSE (Table 2: 44.7, 29.9, 23.9 mm), i.e. their smallest [mm].
ADMISSIBLE_RMSE_MM = float(min(metrics.PAPER_TABLE2[c]["rmse_mm"] for c in ("mpc1", "mpc2", "mpc3")))
#: Grid of the screening bound [s]: 10 plant steps. On the v1 trajectory it gives 33.6 mm
#: against 34.5 mm on the plant grid (same relaxation, no tightenings; 0.24 s against 4.9 s).
SCREEN_DT_S = 5e-3
#: The screening bound the search aims below [mm]: 5 % under the limit, room for the plant
#: grid's certificate being a little higher than the screen (2.6 % on the v1 trajectory).
SCREEN_TARGET_MM = 0.95 * ADMISSIBLE_RMSE_MM
#: Tightenings of the certificate: none, the base relaxation (valid for runs that never touch
#: the end stops), about 5 s on a 20 s trajectory. Tightenings only raise the bound; on the
#: shipped best, fp_rate raised it by 0.05 % (21.438 -> 21.448 mm) for 27 s of solving, so the
#: whole candidate set is certified with the base relaxation and the best (with the member
#: nearest the limit) is rechecked with ``lower_bound``'s default tightenings.
CERT_TIGHTENINGS: tuple = ()
#: Most candidates confirmed with the certified bound (spread evenly over the candidates, best
#: first); the others are reported as candidates, not members.
MAX_CONFIRM = 200
#: The three Table 2 figures matched.
FIGURE_KEYS = ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N")
#: Controllers of Table 2, in its column order.
CONTROLLERS = CONTROLLER_NAMES
#: The paper's RMSE ranking, best first (from Table 2: MPC3 < MPC2 < MPC1 < linear).
PAPER_RANKING = tuple(metrics.ranking(metrics.PAPER_TABLE2))


def paper_target() -> dict[str, float]:
    """The linear controller's three figures of Table 2."""
    return {k: float(metrics.PAPER_TABLE2["linear"][k]) for k in FIGURE_KEYS}


# ---------------------------------------------------------------------------- one run

def _run_controller(params: Params, scenario, controller: str) -> dict:
    """The one call of the closed loop: the figures of one run (re-point this at merge)."""
    from hpea_analysis.sim.loop import SimOptions, run

    r = run(controller, scenario, params, SimOptions())
    sat = metrics.saturation_fractions(r)
    return {"rmse_mm": metrics.rmse_mm(r), "mean_abs_fp_N": metrics.mean_abs_fp_N(r),
            "mean_abs_fe_N": metrics.mean_abs_fe_N(r), "valve_at_1": sat["valve_at_1"],
            "F_e_at_limit": sat["F_e_at_limit"],
            "valve_saturation_events": sat["valve_saturation_events"],
            "F_e_saturation_events": sat["F_e_saturation_events"], "completed": bool(r.completed)}


def _run_linear(params: Params, scenario) -> dict:
    """Figures of the linear controller (26)-(27) on ``scenario``."""
    return _run_controller(params, scenario, "linear")


def linear_figures(theta: Mapping[str, float], params: Params = TABLE1) -> dict:
    """Linear-controller figures of the family member at ``theta``."""
    return _run_linear(params, family_scenario(theta))


def screen_bound_mm(scenario, params: Params = TABLE1) -> float:
    """Screening lower bound [mm]: :func:`~hpea_analysis.analysis.limits.lower_bound` on a
    :data:`SCREEN_DT_S` grid without tightenings (for the search; not the certificate)."""
    from hpea_analysis.analysis.limits import lower_bound

    return float(lower_bound(scenario, params, dt=SCREEN_DT_S, tightenings=()).rmse_mm)


def certified_bound(scenario, params: Params = TABLE1, tightenings=None) -> dict:
    """The certified lower bound on the plant grid with ``tightenings`` (default
    :data:`CERT_TIGHTENINGS`): :meth:`~hpea_analysis.analysis.limits.LowerBound.to_dict` less
    the assumptions."""
    from hpea_analysis.analysis.limits import lower_bound

    tt = CERT_TIGHTENINGS if tightenings is None else tuple(tightenings)
    d = lower_bound(scenario, params, tightenings=tt).to_dict()
    d.pop("assumptions", None)
    return d


def is_admissible(figures: Mapping, target: Mapping, tol: float = TOL_REL) -> bool:
    """A linear match (:func:`is_match`) whose certified bound ``bound_mm`` is at most
    :data:`ADMISSIBLE_RMSE_MM`."""
    b = figures.get("bound_mm")
    return bool(is_match(figures, target, tol) and b is not None and b <= ADMISSIBLE_RMSE_MM)


def _penalty(figures: Mapping, tol: float = TOL_REL) -> float:
    """Screening bound's excess over :data:`SCREEN_TARGET_MM` in units of ``tol`` of the limit."""
    b = figures.get("bound_screen_mm")
    return 0.0 if b is None else max(0.0, (b - SCREEN_TARGET_MM) / (tol * ADMISSIBLE_RMSE_MM))


def residuals(figures: Mapping[str, float], target: Mapping[str, float], tol: float = TOL_REL) -> np.ndarray:
    """``(figure / target - 1) / tol`` per :data:`FIGURE_KEYS`: |r| <= 1 is within tolerance."""
    return np.array([(figures[k] / target[k] - 1.0) / tol for k in FIGURE_KEYS])


def is_match(figures: Mapping[str, float], target: Mapping[str, float], tol: float = TOL_REL) -> bool:
    """Within ``tol`` on all three figures, and the described saturations are there."""
    if not figures.get("completed", True):
        return False
    return bool(np.max(np.abs(residuals(figures, target, tol))) <= 1.0
                and figures["valve_saturation_events"] >= MIN_SATURATION_EVENTS
                and figures["F_e_saturation_events"] >= MIN_SATURATION_EVENTS)


@dataclass(frozen=True)
class Evaluation:
    """One family member and its linear-controller figures.

    ``theta`` is a tuple of ``(name, value)`` pairs in the family's parameter order;
    ``figures`` holds the keys of :func:`_run_controller`; ``origin`` says which part of the
    search made the run (``"sobol"``, ``"start K"`` for the K-th least-squares descent,
    ``"profile"``).
    """

    theta: tuple
    figures: Mapping
    origin: str = ""

    @property
    def theta_dict(self) -> dict[str, float]:
        return dict(self.theta)

    def misfit(self, target, tol=TOL_REL) -> float:
        """Largest |residual| (<= 1: within tolerance)."""
        return float(np.max(np.abs(residuals(self.figures, target, tol))))

    def score(self, target, tol=TOL_REL) -> float:
        """Largest of the misfit and the screening bound's penalty (the admissible search's
        objective; the misfit alone when no screening bound was computed)."""
        return max(self.misfit(target, tol), _penalty(self.figures, tol))


def _evaluate(params, theta: Mapping[str, float], origin: str = "", screen: bool = False) -> Evaluation:
    th = tuple((k, float(v)) for k, v in theta.items())
    sc = family_scenario(dict(th))
    figs = _run_linear(params, sc)
    if screen:
        figs["bound_screen_mm"] = screen_bound_mm(sc, params)
    return Evaluation(th, figs, origin)


def _eval_batch(params, family: TrajectoryFamily, units, screen: bool = False) -> list:
    return [_evaluate(params, family.theta_from_unit(u), "sobol", screen) for u in units]


def _certify(params, theta: Mapping[str, float]) -> dict:
    return certified_bound(family_scenario(dict(theta)), params)


def _eval_thetas(params, thetas) -> list:
    return [_evaluate(params, th, "profile") for th in thetas]


class _BudgetSpent(Exception):
    pass


def _least_squares_start(params, family: TrajectoryFamily, u0, target, tol, max_evals: int,
                         origin: str = "", screen: bool = False) -> list:
    """One least-squares descent from ``u0``; every evaluation it made (at most ``max_evals``).
    With ``screen`` the residuals have a fourth entry, the screening bound's penalty."""
    from scipy.optimize import least_squares

    done: list = []

    def fun(u):
        if len(done) >= max_evals:
            raise _BudgetSpent
        ev = _evaluate(params, family.theta_from_unit(np.clip(u, 0.0, 1.0)), origin, screen)
        done.append(ev)
        r = residuals(ev.figures, target, tol)
        return np.r_[r, _penalty(ev.figures, tol)] if screen else r

    try:
        least_squares(fun, np.asarray(u0, float), bounds=(0.0, 1.0), method="trf",
                      diff_step=DIFF_STEP, x_scale=1.0, ftol=1e-6, xtol=1e-6, gtol=1e-8,
                      max_nfev=max_evals)
    except _BudgetSpent:
        pass
    return done


# ---------------------------------------------------------------------------- the search

@dataclass(frozen=True)
class IdentifyResult:
    """Outcome of :func:`identify`.

    Attributes
    ----------
    family : TrajectoryFamily
    target : dict
        The matched figures (the paper's linear column by default).
    tol : float
        Relative tolerance per figure.
    seed, budget : int
        Sobol seed; number of linear runs allowed for the search.
    n_evaluations : int
        Linear runs made by the search (the profile's runs excluded).
    n_starts : int
        Least-squares descents made.
    best : Evaluation
        The smallest misfit of all runs (a match when ``members`` is not empty).
    members : tuple of Evaluation
        The matching set, smallest misfit first.
    identifiability : dict
        See :func:`identifiability` (over ``members``).
    admissible : bool
        True when the search asked for admissibility (``members`` is then the admissible set).
    n_candidates : int
        Linear matches whose screening bound is <= :data:`ADMISSIBLE_RMSE_MM` (admissible search).
    n_confirmed : int
        Candidates given the certified bound.
    linear_members : int
        Linear matches among all runs (the v1 notion of the matching set), admissible or not.
    best_linear : Evaluation or None
        The smallest linear misfit of all runs, bound aside (admissible search).
    evaluations : tuple of Evaluation
        Every run of the search (Sobol screening and descents; the profile's runs excluded).
    """

    family: TrajectoryFamily
    target: Mapping
    tol: float
    seed: int
    budget: int
    n_evaluations: int
    n_starts: int
    best: Evaluation
    members: tuple
    identifiability: Mapping
    admissible: bool = False
    n_candidates: int = 0
    n_confirmed: int = 0
    linear_members: int = 0
    best_linear: Evaluation | None = None
    evaluations: tuple = ()

    @property
    def member_origins(self) -> dict[str, int]:
        """Members per origin (``"sobol"``, ``"start K"``): how many independent parts of the
        search reached the matching set."""
        out: dict[str, int] = {}
        for m in self.members:
            out[m.origin] = out.get(m.origin, 0) + 1
        return out

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {"target": dict(self.target), "tol_rel": self.tol, "seed": self.seed,
                "budget": self.budget, "n_evaluations": self.n_evaluations,
                "n_starts": self.n_starts, "member_origins": self.member_origins,
                "family_bounds": self.family.describe(),
                "best": {"theta": self.best.theta_dict, "figures": dict(self.best.figures),
                         "misfit": self.best.misfit(self.target, self.tol),
                         "is_match": is_match(self.best.figures, self.target, self.tol)},
                "members": [{"theta": m.theta_dict, "figures": dict(m.figures), "origin": m.origin}
                            for m in self.members],
                "identifiability": self.identifiability,
                "family": self.family.kind, "admissible": self.admissible,
                "admissible_rmse_mm": ADMISSIBLE_RMSE_MM if self.admissible else None,
                "screen_dt_s": SCREEN_DT_S if self.admissible else None,
                "screen_target_mm": SCREEN_TARGET_MM if self.admissible else None,
                "n_candidates": self.n_candidates, "n_confirmed": self.n_confirmed,
                "linear_members": self.linear_members,
                "best_linear": None if self.best_linear is None else
                {"theta": self.best_linear.theta_dict, "figures": dict(self.best_linear.figures),
                 "misfit": self.best_linear.misfit(self.target, self.tol)},
                "evaluations": _evaluations_table(self.family, self.evaluations)}


#: Columns of the evaluations table after the family parameters (``None`` where not computed).
EVALUATION_COLUMNS = FIGURE_KEYS + ("valve_saturation_events", "F_e_saturation_events", "completed",
                                    "bound_screen_mm")


def _evaluations_table(family: TrajectoryFamily, evaluations) -> dict:
    """Every run as one row: the family parameters, :data:`EVALUATION_COLUMNS` and the origin."""
    cols = list(family.names) + list(EVALUATION_COLUMNS) + ["origin"]
    rows = [[ev.theta_dict[n] for n in family.names] + [ev.figures.get(k) for k in EVALUATION_COLUMNS]
            + [ev.origin] for ev in evaluations]
    return {"columns": cols, "rows": rows}


def _progress(total, desc, progress):
    from tqdm import tqdm
    import sys

    return tqdm(total=total, desc=desc, file=sys.stderr,
                disable=None if progress is None else not progress, leave=False)


def _map(fn, jobs, workers: int, desc: str, progress, weights=None) -> list:
    """``[fn(*job) for job in jobs]`` in order, on ``workers`` processes (1: in this process;
    :func:`hpea_analysis.parallel.process_map`), with a progress bar weighted by ``weights``."""
    weights = weights or [1] * len(jobs)
    with _progress(sum(weights), desc, progress) as bar:
        return process_map(fn, jobs, workers, on_done=lambda i: bar.update(weights[i]))


def _distinct_starts(units: np.ndarray, order: np.ndarray, n: int, min_dist: float = 0.25) -> list:
    """The first ``n`` points of ``order`` at least ``min_dist`` apart (unit cube, max norm)."""
    picked: list = []
    for i in order:
        if all(np.max(np.abs(units[i] - units[j])) >= min_dist for j in picked):
            picked.append(int(i))
        if len(picked) == n:
            break
    for i in order:  # too few distinct ones: fill with the best of the rest
        if len(picked) == n:
            break
        if int(i) not in picked:
            picked.append(int(i))
    return picked


def identify(family: TrajectoryFamily, params: Params = TABLE1, target: Mapping | None = None,
             tol: float = TOL_REL, seed: int = 0, budget: int = 1200, workers: int = 2,
             n_starts: int | None = None, profile_points: int = 9, progress=None,
             admissible: bool = False, max_confirm: int = MAX_CONFIRM) -> IdentifyResult:
    """Find the family members whose linear run matches ``target`` (default: the paper's).

    Parameters
    ----------
    family : TrajectoryFamily
        The search space (fixed parameters have ``lower == upper``).
    params : Params
        The plant (Table 1 by default; not fitted).
    target : mapping, optional
        ``rmse_mm``, ``mean_abs_fp_N``, ``mean_abs_fe_N``; default :func:`paper_target`.
    tol : float
        Relative tolerance per figure (:data:`TOL_REL`).
    seed : int
        Seed of the scrambled Sobol screening (the whole search is deterministic given it).
    budget : int
        Runs for the search (each a linear run, plus a screening bound when ``admissible``):
        about 40 % Sobol screening (a power of two), the rest split over the least-squares starts.
    workers : int
        Processes (:func:`hpea_analysis.parallel.process_map`); 1 runs in this process.
    n_starts : int, optional
        Least-squares starts (default: the descent budget over :data:`JACOBIANS_PER_START`
        Jacobians, at least 2), from the best mutually distant Sobol points.
    profile_points : int
        Points per parameter of the misfit slice through the best run (0: none).
    progress : bool or None
        tqdm bars on stderr (None: only on a terminal).
    admissible : bool
        Also require the certified lower bound <= :data:`ADMISSIBLE_RMSE_MM` (see the module
        docstring): the search minimises the linear misfit with the screening bound's penalty,
        and ``members`` is the admissible set (candidates confirmed with the certified bound,
        at most ``max_confirm`` of them).
    """
    from scipy.stats import qmc

    target = dict(target or paper_target())
    free = family.free_names
    d = len(free)
    score = (lambda e: e.score(target, tol)) if admissible else (lambda e: e.misfit(target, tol))
    if d == 0:
        ev = _evaluate(params, family.theta_from_unit([]), screen=admissible)
        evals = [ev]
        starts = []
    else:
        n_screen = 2 ** int(math.floor(math.log2(max(4, 0.4 * budget))))
        n_starts = n_starts or max(2, (budget - n_screen) // (JACOBIANS_PER_START * (d + 1)))
        per_start = max(2 * (d + 1), (budget - n_screen) // n_starts)
        units = qmc.Sobol(d, scramble=True, seed=seed).random(n_screen)
        chunk = 8
        batches = [units[i:i + chunk] for i in range(0, n_screen, chunk)]
        screened = [ev for bt in _map(_eval_batch, [(params, family, bt, admissible) for bt in batches],
                                      workers, "identify: Sobol screening", progress,
                                      [len(bt) for bt in batches])
                    for ev in bt]
        mis = np.array([score(ev) for ev in screened])
        starts = _distinct_starts(units, np.argsort(mis, kind="stable"), n_starts)
        descents = _map(_least_squares_start,
                        [(params, family, units[i], target, tol, per_start, f"start {k}", admissible)
                         for k, i in enumerate(starts)], workers,
                        "identify: least squares", progress)
        evals = screened + [ev for dsc in descents for ev in dsc]
    seen = set()
    matches = []
    for ev in sorted(evals, key=score):
        key = tuple(round(v, 9) for _, v in ev.theta)
        if key in seen or not is_match(ev.figures, target, tol):
            continue
        seen.add(key)
        matches.append(ev)
    best_linear = min(evals, key=lambda e: e.misfit(target, tol))
    n_cand = n_conf = 0
    if admissible:
        cands = [ev for ev in matches if ev.figures["bound_screen_mm"] <= ADMISSIBLE_RMSE_MM]
        n_cand = len(cands)
        pick = _pick(len(cands), max_confirm)
        certs = _map(_certify, [(params, cands[i].theta_dict) for i in pick], workers,
                     "identify: certified bounds", progress)
        n_conf = len(pick)
        members = []
        for i, cert in zip(pick, certs):
            ev = cands[i]
            figs = {**ev.figures, "bound_mm": float(cert["rmse_mm"]), "bound_status": cert["status"],
                    "bound_tightenings": list(cert["tightenings"]), "bound_dt_s": cert["dt"]}
            ev2 = Evaluation(ev.theta, figs, ev.origin)
            if is_admissible(figs, target, tol):
                members.append(ev2)
        # the best: the admissible member of smallest misfit, else the run of smallest score
        best = min(members, key=lambda e: e.misfit(target, tol)) if members else min(evals, key=score)
    else:
        members = matches
        best = best_linear
    prof = _profile(family, params, best, target, tol, profile_points, workers, progress)
    return IdentifyResult(family, target, tol, seed, budget, len(evals), len(starts), best,
                          tuple(members),
                          identifiability(family, members, prof, best, target, tol, evals),
                          admissible, n_cand, n_conf, len(matches), best_linear if admissible else None,
                          tuple(evals))


def _profile(family, params, best, target, tol, points, workers, progress) -> list:
    """Misfit along each free parameter through ``best`` (the others held): a slice."""
    if points <= 0:
        return []
    jobs, where = [], []
    for b in family.bounds:
        if not b.free:
            continue
        for v in np.linspace(b.lower, b.upper, points):
            th = best.theta_dict
            th[b.name] = float(v)
            jobs.append(th)
            where.append((b.name, float(v)))
    evs = [ev for part in _map(_eval_thetas, [(params, [th]) for th in jobs], workers,
                               "identify: misfit slices", progress) for ev in part]
    return [{"parameter": n, "value": v, "misfit": ev.misfit(target, tol),
             "is_match": is_match(ev.figures, target, tol)} for (n, v), ev in zip(where, evs)]


#: Bins per parameter of the misfit envelope (:func:`identifiability`).
ENVELOPE_BINS = 10


def _envelope(b, evaluations: Sequence[Evaluation], target, tol) -> list:
    """Smallest misfit of all runs in each of :data:`ENVELOPE_BINS` bins of parameter ``b``."""
    if not evaluations:
        return []
    v = np.array([e.theta_dict[b.name] for e in evaluations])
    mis = np.array([e.misfit(target, tol) for e in evaluations])
    edges = np.linspace(b.lower, b.upper, ENVELOPE_BINS + 1)
    idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, ENVELOPE_BINS - 1)
    out = []
    for k in range(ENVELOPE_BINS):
        sel = idx == k
        out.append({"lower": float(edges[k]), "upper": float(edges[k + 1]), "n_runs": int(sel.sum()),
                    "min_misfit": float(mis[sel].min()) if sel.any() else None})
    return out


def identifiability(family: TrajectoryFamily, members: Sequence[Evaluation], profile: list,
                    best: Evaluation, target, tol, evaluations: Sequence[Evaluation] = ()) -> dict:
    """Which parameters the data pin down.

    Per free parameter: the matching set's min and max, their span relative to the family
    interval (``rel_span``), ``pinned`` (``rel_span`` <= :data:`PINNED_REL_SPAN`); the misfit
    slice through the best run (``profile``: value, misfit, is_match, the other parameters
    held); and the misfit envelope over every run of the search (``envelope``: per bin of the
    interval the smallest misfit found there, ``None`` where no run fell; misfit <= 1 is a
    match in the figures, the saturation condition aside)."""
    out = {}
    for b in family.bounds:
        if not b.free:
            out[b.name] = {"free": False, "value": b.lower, "unit": b.unit}
            continue
        vals = np.array([m.theta_dict[b.name] for m in members]) if members else np.array([])
        rec = {"free": True, "unit": b.unit, "lower": b.lower, "upper": b.upper,
               "best": best.theta_dict[b.name]}
        if vals.size:
            rel = float((vals.max() - vals.min()) / b.span)
            rec.update({"min": float(vals.min()), "max": float(vals.max()), "rel_span": rel,
                        "pinned": bool(rel <= PINNED_REL_SPAN)})
        else:
            rec.update({"min": None, "max": None, "rel_span": None, "pinned": None})
        rec["profile"] = [{"value": p["value"], "misfit": p["misfit"], "is_match": p["is_match"]}
                          for p in profile if p["parameter"] == b.name]
        rec["envelope"] = _envelope(b, evaluations, target, tol)
        out[b.name] = rec
    return out


# ---------------------------------------------------------------------------- Table 2

@dataclass(frozen=True)
class Table2Result:
    """Table 2 on the identified trajectories (see :func:`table2_on_identified`).

    Attributes
    ----------
    best : dict
        Controller -> figures on the best match.
    best_ranking : tuple
        Controllers by RMSE on the best match, best first.
    best_claims : list
        :func:`~hpea_analysis.analysis.metrics.claims_table` on the best match.
    members : list
        Per member used: theta, controller -> figures, ranking, ``paper_ranking_holds``.
    spread : dict
        Controller -> figure -> min, max, mean over the members used.
    paper_ranking_fraction : float
        Fraction of the members used whose RMSE ranking is the paper's (:data:`PAPER_RANKING`).
    claims_spread : list
        Per claim: the paper's %, min/max/mean of ours over the members, fraction where the
        claimed ordering holds.
    """

    best: Mapping
    best_ranking: tuple
    best_claims: list
    members: list
    spread: Mapping
    paper_ranking_fraction: float
    claims_spread: list

    def to_dict(self) -> dict:
        return {"paper": {c: {k: metrics.PAPER_TABLE2[c][k] for k in FIGURE_KEYS} for c in CONTROLLERS},
                "paper_ranking": list(PAPER_RANKING),
                "best": {c: dict(f) for c, f in self.best.items()},
                "best_ranking": list(self.best_ranking), "best_claims": self.best_claims,
                "members": self.members, "spread": self.spread,
                "paper_ranking_fraction": self.paper_ranking_fraction,
                "claims_spread": self.claims_spread}


def _run_named(params, theta, controller) -> dict:
    return _run_controller(params, family_scenario(theta), controller)


def _pick(n_total: int, n: int) -> list:
    """``n`` indices spread evenly over ``range(n_total)`` (always the first)."""
    if n_total <= n:
        return list(range(n_total))
    return sorted({int(round(i)) for i in np.linspace(0, n_total - 1, n)})


def table2_on_identified(best_theta: Mapping[str, float], member_thetas: Sequence[Mapping[str, float]],
                         params: Params = TABLE1, max_members: int = 8, workers: int = 2,
                         progress=None) -> Table2Result:
    """MPC1-3 and the linear controller on the best match and on up to ``max_members`` members
    (spread evenly over the list, which :func:`identify` orders by misfit)."""
    use = [dict(member_thetas[i]) for i in _pick(len(member_thetas), max_members)]
    thetas = [dict(best_theta)] + use
    jobs = [(params, th, c) for th in thetas for c in CONTROLLERS]
    figs = _map(_run_named, jobs, workers, "identify: Table 2 runs", progress)
    per = [{c: figs[i * len(CONTROLLERS) + j] for j, c in enumerate(CONTROLLERS)}
           for i in range(len(thetas))]
    best = per[0]
    best_rank = tuple(metrics.ranking(best))
    rows = []
    for th, f in zip(use, per[1:]):
        rk = metrics.ranking(f)
        rows.append({"theta": th, "figures": f, "ranking": rk,
                     "paper_ranking_holds": tuple(rk) == PAPER_RANKING,
                     "claims": metrics.claims_table(f)})
    spread = {}
    for c in CONTROLLERS:
        spread[c] = {}
        for k in FIGURE_KEYS:
            v = np.array([r["figures"][c][k] for r in rows]) if rows else np.array([np.nan])
            spread[c][k] = {"min": float(np.min(v)), "max": float(np.max(v)), "mean": float(np.mean(v)),
                            "paper": metrics.PAPER_TABLE2[c][k]}
    frac = float(np.mean([r["paper_ranking_holds"] for r in rows])) if rows else float("nan")
    claims_spread = []
    for i, cl in enumerate(metrics.PAPER_CLAIMS):
        ours = np.array([r["claims"][i]["ours_pct"] for r in rows]) if rows else np.array([np.nan])
        holds = [r["claims"][i]["ordering_holds"] for r in rows]
        claims_spread.append({"claim": cl.text, "paper_pct": cl.pct, "min_pct": float(np.min(ours)),
                              "max_pct": float(np.max(ours)), "mean_pct": float(np.mean(ours)),
                              "ordering_holds_fraction": float(np.mean(holds)) if holds else float("nan")})
    return Table2Result(best, best_rank, metrics.claims_table(best), rows, spread, frac, claims_spread)
