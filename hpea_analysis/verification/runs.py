"""Closed-loop runs for V7-V10 and V19: a :class:`~hpea_analysis.verification.draws.RunCase`
run on (perturbed) plant parameters, a short run with injected solver faults, and the
figures and problems read from a run.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np

from hpea_analysis.control.mpc import build_mpc
from hpea_analysis.control.settings import nominal_model_settings
from hpea_analysis.params import Params
from hpea_analysis.tolerances import RATE_TOL
from hpea_analysis.verification.doubles import Recorder, fault_factory
from hpea_analysis.verification.draws import RunCase, perturbed_params

__all__ = ["run_case", "random_run", "closed_loop_figures", "fault_run", "check_fault_run"]


def run_case(name: str, pp: Params, case: RunCase, n_samples: int, ctrl=None, faults=None,
             settings=None):
    """One closed loop (V10): MPC ``name`` on plant parameters ``pp`` from ``case``.

    ``ctrl`` (built for ``pp``) is reused when given (reset with the case's previous input);
    otherwise one is built, with ``faults`` injected when given. Returns
    ``(result, recorder, controller)``.
    """
    from hpea_analysis.sim.loop import SimOptions, run

    if ctrl is None:
        store: list = []
        kw = {"session_factory": fault_factory(faults, store)} if faults else {}
        ctrl = build_mpc(name, pp, settings=settings, **kw)
    u_prev = case.u_prev(ctrl.settings)
    rec = Recorder(ctrl, u_prev=u_prev)
    T = n_samples * ctrl.Ts
    r = run(rec, case.scenario(pp, n_samples, ctrl.Ts), pp, SimOptions(x0=case.x0(pp), duration=T))
    return r, rec, ctrl


def random_run(rng: np.random.Generator, name: str, p: Params, n_samples: int, faults=None,
               perturb: bool = True):
    """:func:`run_case` with perturbed plant parameters (:func:`perturbed_params`) and a
    random :class:`RunCase`. Returns ``(result, recorder, controller, plant_params)``."""
    pp = perturbed_params(rng, p) if perturb else p
    settings = nominal_model_settings(name, p, pp) if perturb else None
    r, rec, ctrl = run_case(name, pp, RunCase.draw(rng), n_samples, faults=faults, settings=settings)
    return r, rec, ctrl, pp


def closed_loop_figures(r, rec, ctrl, pp) -> dict[str, Any]:
    """V6-V10 figures of one closed-loop run: usable inputs, bounds, rates, certificates."""
    lo, hi = rec.command_space.lower, rec.command_space.upper
    app = np.asarray(r.cmd_applied, float)
    usable = np.all(np.isfinite(app), axis=1) & np.all(app >= lo, axis=1) & np.all(app <= hi, axis=1)
    plant_ok = (np.all(np.isfinite(r.u_v)) and np.all(r.u_v >= 0.0) and np.all(r.u_v <= 1.0)
                and np.all(np.abs(r.F_e) <= pp.F_e_max))
    solved = [i for i in rec.log if i[0] == "solved"]
    kkt = max((float(i[2].get("kkt_max_rel", math.nan)) for i in solved), default=0.0)
    qpbv = max((float(i[2].get("max_bound_violation", math.nan)) for i in solved), default=0.0)
    cmd = np.asarray(r.cmd, float)
    s = ctrl.settings
    cmd_excess = float(max(np.max((cmd - np.asarray(s.u_max)) / np.asarray(s.input_scale)),
                           np.max((np.asarray(s.u_min) - cmd) / np.asarray(s.input_scale)), 0.0))
    c = r.counters
    # (19) against the controller's own previous input before the first sample (u_init or the
    # reset value; the closed loop's counter compares the first command with its initial zero
    # command instead)
    rate_ex, rate_n = 0.0, 0
    if s.du_min is not None and len(app):
        u0 = np.asarray(s.u_init if rec.u_prev is None else rec.u_prev, float)
        d = np.diff(np.vstack([u0[None, :], app]), axis=0)
        ex = np.maximum(np.max(d - np.asarray(s.du_max, float), axis=1),
                        np.max(np.asarray(s.du_min, float) - d, axis=1))
        rate_ex = float(max(np.max(ex), 0.0))
        rate_n = int(np.sum(ex > RATE_TOL))
    return {
        "completed": bool(r.completed), "samples": int(len(app)),
        "unusable_samples": int(np.sum(~usable)) + c["loop_holds"] + c["bound_violations"],
        "applied_out_of_bounds": int(c["applied_out_of_bounds"]) + (0 if plant_ok else 1),
        "max_rate_excess_N": rate_ex, "rate_violations": rate_n,
        "loop_rate_excess_N": float(c["max_rate_excess"]),
        "solver_failures": int(c["solver_failures"]), "fallbacks": int(c["fallbacks"]),
        "max_kkt_rel": kkt, "max_qp_bound_violation": qpbv, "max_command_excess_scaled": cmd_excess,
    }


def fault_run(name: str, p: Params, faults: dict[int, str], n_samples: int = 30, delay_s: float = 0.0,
              edit=None):
    """MPC ``name`` on a short fixed reference with ``faults`` injected (by solve index);
    ``edit`` as for :func:`~hpea_analysis.control.mpc.build_mpc`."""
    from hpea_analysis.sim.scenarios import Scenario, Segment
    from hpea_analysis.sim.loop import SimOptions, run

    store: list = []
    ctrl = build_mpc(name, p, session_factory=fault_factory(faults, store, delay_s), edit=edit)
    rec = Recorder(ctrl)
    T = n_samples * ctrl.Ts
    sc = Scenario((Segment("step", 0.4 * T, to=0.02), Segment("sine", 0.6 * T + ctrl.Ts, amplitude=0.015,
                                                               frequency=2.0)), 0.0, "faults")
    r = run(rec, sc, p, SimOptions(duration=T))
    return r, rec, ctrl, store


def check_fault_run(r, rec, ctrl, p: Params, fault_samples: Iterable[int], expected: str | None,
                    recover_after: int | None = None) -> list[str]:
    """Problems of a fault-injected run (empty when V19 holds): at every faulty sample the
    status is ``expected`` and a fallback is taken; every applied input is finite and within
    the input (and MPC2 rate) bounds; the failures are counted by the closed loop and the
    controller; after ``recover_after`` every sample is solved again."""
    bad = []
    fs = sorted(set(fault_samples))
    lo, hi = rec.command_space.lower, rec.command_space.upper
    app = np.asarray(r.cmd_applied, float)
    for j in fs:
        st, fb, _ = rec.log[j]
        if expected is not None and st != expected:
            bad.append(f"sample {j}: status {st!r}, expected {expected!r}")
        if not fb:
            bad.append(f"sample {j}: no fallback taken")
    if not np.all(np.isfinite(app)):
        bad.append("non-finite applied input")
    elif np.any(app < lo) or np.any(app > hi):
        bad.append("applied input beyond its bounds")
    f = closed_loop_figures(r, rec, ctrl, p)
    if f["rate_violations"]:
        bad.append(f"rate bound exceeded by {f['max_rate_excess_N']:.3g} N")
    if r.counters["applied_out_of_bounds"] or r.counters["nonfinite_commands"] or r.counters["loop_holds"]:
        bad.append(f"closed loop counters {r.counters}")
    if r.counters["solver_failures"] != len(fs):
        bad.append(f"solver_failures = {r.counters['solver_failures']}, injected {len(fs)}")
    if r.counters["fallbacks"] != len(fs):
        bad.append(f"fallbacks = {r.counters['fallbacks']}, injected {len(fs)}")
    n_ctrl_fail = sum(ctrl.counters["failures"].values())
    if n_ctrl_fail != len(fs):
        bad.append(f"controller counted {n_ctrl_fail} failures, injected {len(fs)}")
    if recover_after is not None:
        later = [j for j in range(recover_after, len(rec.log)) if rec.log[j][0] != "solved"]
        if later:
            bad.append(f"not recovered: samples {later[:5]} not solved")
    return bad

