"""The benchmark's focused probes, ``hpea bench PROBE``: one question each, answered by one
interleaved measurement, printed (``--json`` also as a document on stdout).

* ``plant``: plant steps per second on one core, against the goal of 1,000,000 RK4 steps/s.
* ``forms``: per-sample controller time against the horizon, condensed against sparse,
  interleaved round by round on ``hpea bench``'s growth scenario.
* ``plan``: a study's planning cost per case, the reference plan against the fast plan.
* ``conditioning``: where MPC1's condensed Hessian's spread comes from, how far exact changes of
  variables reduce it, and what each QP form and backend costs on MPC1's recorded QPs.
* ``daqp``: what a DAQP solve costs through ``daqp.solve``, through our session (DAQP's C
  ``daqp_quadprog`` from Python) and from compiled code, on MPC1-3's recorded QPs.

The full benchmark (``hpea bench`` with no probe) measures against the paper and peers and
writes ``reports/bench.json``; a probe writes nothing.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np

from hpea_analysis.params import TABLE1, HPEAInputError

__all__ = ["PROBES", "GOAL_STEPS_PER_S", "plant_probe", "forms_probe", "plan_probe", "hessian_conditioning",
           "conditioning_probe", "daqp_probe", "cli_probe"]

#: The plant-alone goal [RK4 steps/s on one core].
GOAL_STEPS_PER_S = 1_000_000


def _positive(name: str, v: int) -> int:
    if v < 1:
        raise HPEAInputError(f"--{name} must be >= 1, got {v}")
    return v


# ---------------------------------------------------------------------------- plant

def plant_probe(steps: int = 200_000, repeats: int = 7, params=TABLE1) -> dict:
    """Plant steps per second (median of ``repeats`` runs of ``steps``) and its verdict."""
    from hpea_analysis.bench.throughput import plant_throughput

    r = plant_throughput(params, steps=steps, repeats=repeats)
    r["goal_steps_per_s"] = GOAL_STEPS_PER_S
    r["verdict"] = "MET" if r["steps_per_s"] >= GOAL_STEPS_PER_S else "NOT MET"
    return r


# ---------------------------------------------------------------------------- forms

def forms_probe(controllers=("mpc1", "mpc2", "mpc3"), horizons=(15, 30, 60, 120), rounds: int = 3,
                log=print) -> dict:
    """Per controller and horizon: the median over ``rounds`` of each run's median per-sample
    time [us] in the condensed and the sparse form (the order alternates round by round, so a
    drift of the machine falls on both), and the solver failures and fallbacks of every run."""
    from hpea_analysis.bench.horizon import growth_scenario
    from hpea_analysis.control.settings import default_settings_for
    from hpea_analysis.sim.loop import SimOptions, run

    sc = growth_scenario()
    forms = ("condensed", "sparse")
    out = {}
    for name in controllers:
        med = {f: {} for f in forms}
        bad = 0
        for h in horizons:
            per = {f: [] for f in forms}
            for k in range(rounds):
                for f in (forms if k % 2 == 0 else forms[::-1]):
                    r = run(name, sc, TABLE1, SimOptions(), default_settings_for(name).replace(N_p=h, formulation=f))
                    per[f].append(float(np.median(np.asarray(r.calc_ns, float))) / 1e3)
                    bad += int(r.counters.get("solver_failures", 0)) + int(r.counters.get("fallbacks", 0))
            for f in forms:
                med[f][h] = float(np.median(per[f]))
            log(f"{name} N_p = {h:4d}: condensed {med['condensed'][h]:9.1f} us  sparse {med['sparse'][h]:9.1f} us"
                f"  condensed / sparse {med['condensed'][h] / med['sparse'][h]:6.2f}")
        d = {"median_us": med, "failures_and_fallbacks": bad}
        lo, hi = min(horizons), max(horizons)
        if hi > lo:
            c, s = med["condensed"], med["sparse"]
            d["growth"] = {"horizons": [lo, hi], "condensed": c[hi] / c[lo], "sparse": s[hi] / s[lo]}
            log(f"{name}: N_p {hi} over {lo}: condensed {c[hi] / c[lo]:.1f}x, sparse {s[hi] / s[lo]:.1f}x; "
                f"solver failures + fallbacks over all runs: {bad}")
        out[name] = d
    return out


# ---------------------------------------------------------------------------- plan

def plan_probe(study: Path, cases: int = 500, rounds: int = 3, log=print) -> dict:
    """Milliseconds per case of :func:`hpea_analysis.study.plan.plan` and of
    :func:`hpea_analysis.study.planning.fast_plan` on the first ``cases`` cases of ``study``,
    interleaved over ``rounds``; the median ratio cancels the machine's drift between rounds."""
    import tomllib

    from hpea_analysis.study.plan import plan
    from hpea_analysis.study.planning import fast_plan
    from hpea_analysis.study.spec import study_from_mapping

    doc = tomllib.loads(Path(study).read_text(encoding="utf-8"))
    doc["runs"] = cases
    spec = study_from_mapping(doc, Path(study))
    rows = []
    for _ in range(rounds):
        row = {}
        for name, fn in (("plan", plan), ("fast_plan", fast_plan)):
            t = time.perf_counter()
            runs = fn(spec)
            row[f"{name}_ms"] = 1e3 * (time.perf_counter() - t) / cases
            row[f"{name}_runs"] = len(runs)
        if row["plan_runs"] != row["fast_plan_runs"]:
            raise RuntimeError(f"plan made {row['plan_runs']} runs, fast_plan {row['fast_plan_runs']}")
        row["ratio"] = row["plan_ms"] / row["fast_plan_ms"]
        rows.append(row)
        log(f"plan {row['plan_ms']:.2f} ms/case, fast_plan {row['fast_plan_ms']:.2f} ms/case (x{row['ratio']:.1f})")
    med = {k: statistics.median(r[k] for r in rows) for k in ("plan_ms", "fast_plan_ms", "ratio")}
    return {"study": str(study), "cases": cases, "rounds": rows, "median": med}


# ---------------------------------------------------------------------------- conditioning

def _cond(M) -> float:
    e = np.linalg.eigvalsh(0.5 * (M + M.T))
    return float(e[-1] / e[0])


def _jacobi(M):
    d = 1.0 / np.sqrt(np.diag(M))
    return d[:, None] * M * d[None, :], d


def hessian_conditioning(m) -> list[tuple[str, float, float]]:
    """(change of variables T, condition number of T' H T, condition number of T) rows for the
    condensed Hessian H of the MPC ``m``: none, Jacobi scaling, Ruiz equilibration, a per-stage
    rotation of the valves onto the pressure-mean direction, that rotation with the pressure-mean
    channel as increments of its running sum, and Jacobi scaling on top of it."""
    q = m.qp
    H = q.H_uu
    N, nu = q.N, q.nu
    rows = [("none (the condensed QP as solved)", _cond(H), 1.0)]
    Hj, d = _jacobi(H)
    rows.append(("Jacobi scaling", _cond(Hj), float(d.max() / d.min())))
    Hr, D = H.copy(), np.ones(H.shape[0])
    for _ in range(50):
        r = 1.0 / np.sqrt(np.sqrt(np.abs(Hr).max(axis=1)))
        Hr, D = r[:, None] * Hr * r[None, :], D * r
    rows.append(("Ruiz equilibration (50 passes)", _cond(Hr), float(D.max() / D.min())))
    B = np.asarray(m.model.B, float)
    C = np.asarray(m.model.C, float)
    b = (C[1, :2] @ B[:2, :4]) * np.asarray(m.settings.input_scale, float)[:4]
    Qr, _ = np.linalg.qr(np.column_stack([b / np.linalg.norm(b), np.eye(4)[:, :3]]))
    Rst = np.eye(nu)
    Rst[:4, :4] = Qr
    T1 = np.kron(np.eye(N), Rst)
    rows.append(("per-stage valve rotation", _cond(T1.T @ H @ T1), float(np.linalg.cond(T1))))
    idx = np.arange(N) * nu
    Dm = np.linalg.inv(np.tril(np.ones((N, N))))  # increments of the running sum
    best = None
    for fac in (1.0, 1e-1, 1e-2, 1e-3):
        Tc = np.eye(N * nu)
        Tc[np.ix_(idx, idx)] = Dm * fac
        T = T1 @ Tc
        c = _cond(T.T @ H @ T)
        if best is None or c < best[1]:
            best = (fac, c, float(np.linalg.cond(T)), T)
    fac, c, ct, T = best
    rows.append((f"rotation + pressure-mean running sum (best factor {fac:g})", c, ct))
    Hj2, d2 = _jacobi(T.T @ H @ T)
    rows.append(("  ... with Jacobi scaling on top", _cond(Hj2), float(np.linalg.cond(T * d2[None, :]))))
    return rows


def _replay_mpc1(n: int) -> list[dict]:
    """The paper scenario's first ``n`` MPC1 QPs from a fresh setup per form and backend:
    certified answers, iterations (median, p95), the guard's wall time per solve [us]."""
    from hpea_analysis.bench.peers import replayed_thetas
    from hpea_analysis.control.mpc import build_mpc
    from hpea_analysis.control.settings import MPC1Settings

    thetas = replayed_thetas("mpc1", TABLE1, n * 0.01 + 0.05)[:n]
    out = []
    for label, kw in (("condensed, PIQP", {"formulation": "condensed"}),
                      ("sparse, PIQP", {"formulation": "sparse"}),
                      ("condensed, DAQP", {"formulation": "condensed", "backend": "daqp"})):
        mp = build_mpc("mpc1", TABLE1, settings=MPC1Settings(**kw))
        q = mp.qp
        nx, nr = q.nx, q.N * q.ny
        its, ts, ok = [], [], 0
        for th in thetas:
            t0 = time.perf_counter()
            sol = mp.solve_qp(th[:nx], th[nx:nx + nr], th[nx + nr:])
            ts.append(time.perf_counter() - t0)
            ok += bool(sol.ok)
            its.append(sol.qp.iterations)
        out.append({"form": label, "certified": ok, "solves": len(thetas), "iterations_median": float(np.median(its)),
                    "iterations_p95": float(np.percentile(its, 95)), "median_us": 1e6 * float(np.median(ts))})
    return out


def conditioning_probe(samples: int = 300, log=print) -> dict:
    """MPC1's condensed Hessian, its changes of variables and the replay of ``samples`` QPs."""
    from hpea_analysis.control.mpc import build_mpc

    m = build_mpc("mpc1")
    ev, V = np.linalg.eigh(m.qp.H_uu)
    top = V[:, -1].reshape(m.qp.N, m.qp.nu)
    low = V[:, 0].reshape(m.qp.N, m.qp.nu)
    doc = {"condition": float(ev[-1] / ev[0]), "eigenvalue_min": float(ev[0]), "eigenvalue_max": float(ev[-1]),
           "largest_eigenvector_stage0": np.round(top[0], 3).tolist(),
           "smallest_eigenvector_stages": sorted(np.argsort(np.abs(low).max(axis=1))[-3:].tolist()),
           "smallest_eigenvector_input": int(np.abs(low).max(axis=0).argmax())}
    log(f"MPC1 condensed Hessian: condition {doc['condition']:.3g}, eigenvalues {ev[0]:.3g} .. {ev[-1]:.3g}")
    log("  largest five: " + ", ".join(f"{e:.3g}" for e in ev[-5:][::-1]))
    log(f"  eigenvector of the largest, stage 0 (u_v1..u_v4, F_e): {doc['largest_eigenvector_stage0']}")
    log(f"  eigenvector of the smallest: largest entries at stages {doc['smallest_eigenvector_stages']}, "
        f"input {doc['smallest_eigenvector_input']}")
    log("\nExact changes of variables of the condensed QP (goal: condition <= 1e6):")
    doc["changes_of_variables"] = []
    for name, c, ct in hessian_conditioning(m):
        doc["changes_of_variables"].append({"change": name.strip(), "condition": c, "condition_of_T": ct})
        log(f"  {name:<58s} cond(T'HT) {c:10.3g}   cond(T) {ct:10.3g}")
    log(f"\nThe paper scenario's first {samples} MPC1 QPs, from a fresh setup each:")
    doc["replay"] = _replay_mpc1(samples)
    for r in doc["replay"]:
        log(f"  {r['form']:<18s} certified {r['certified']}/{r['solves']}  iterations median "
            f"{r['iterations_median']:g} p95 {r['iterations_p95']:g}  {r['median_us']:8.0f} us per solve "
            "(median, guard included)")
    return doc


# ---------------------------------------------------------------------------- daqp

def _compiled_solves():
    import numba

    from hpea_analysis.control.daqp_c import quadprog

    @numba.njit(cache=True)
    def solves(prob, sett, res, r_i4, r_f8, f, bu, bl, F, BU, BL, flags, own):  # pragma: no cover
        for j in range(F.shape[0]):
            f[:] = F[j]
            bu[:] = BU[j]
            bl[:] = BL[j]
            flag, _, solve_s, setup_s = quadprog(prob, sett, res, r_i4, r_f8)
            flags[j] = flag
            own[j, 0] = setup_s
            own[j, 1] = solve_s

    return solves


def daqp_probe(controllers=("mpc1", "mpc2", "mpc3"), samples: int = 400, rounds: int = 5,
               log=print) -> dict:
    """Per controller, on the first ``samples`` QPs of its closed loop on the paper scenario
    (DAQP backend): the median over ``rounds`` of the time per solve [us] of ``daqp.solve`` (the
    Python interface, the former session's call), of DAQP's C ``daqp_quadprog`` by ctypes from
    Python (the session's call now) and of the same call from compiled code (the loop over the
    samples compiled), the three in turn in each round; DAQP's own setup and solve times (medians,
    as it reports them); and whether the three gave the same exit flags and answers. Around each
    call, the session's own checks cost the same either way."""
    import daqp

    from hpea_analysis.bench.peers import replayed_thetas
    from hpea_analysis.control.mpc import build_mpc
    from hpea_analysis.control.settings import default_settings_for

    solves = _compiled_solves()
    doc = {"samples": samples, "rounds": rounds, "controllers": {}}
    for name in controllers:
        m = build_mpc(name, TABLE1, settings=default_settings_for(name).replace(backend="daqp"))
        thetas = replayed_thetas(name, TABLE1, scenario=None)[:samples]
        sess = m.session._session
        q = sess._qp
        n, p = sess._n, sess._p
        F = np.empty((len(thetas), q.f.size))
        BU = np.repeat(q.bupper[None, :], len(thetas), axis=0)
        BL = np.repeat(q.blower[None, :], len(thetas), axis=0)
        for j, th in enumerate(thetas):
            c, hl, hu = m.qp.vectors(th)
            F[j] = c
            BU[j, n + p:], BL[j, n + p:] = hu, hl
        kw = dict(sess.settings.items())
        flags = np.zeros(len(thetas), np.int64)
        own = np.zeros((len(thetas), 2))
        solves(*q.args, q.f, q.bupper, q.blower, F[:1], BU[:1], BL[:1], flags[:1], own[:1])
        times = {"daqp.solve": [], "ctypes": [], "compiled": []}
        same = True
        for _ in range(rounds):
            t0 = time.perf_counter()
            ref = [daqp.solve(q.H, F[j], q.A, BU[j], BL[j], q.sense, **kw) for j in range(len(thetas))]
            t1 = time.perf_counter()
            got = []
            for j in range(len(thetas)):
                q.f[:], q.bupper[:], q.blower[:] = F[j], BU[j], BL[j]
                got.append((q.solve()[0], q.x.copy()))
            t2 = time.perf_counter()
            solves(*q.args, q.f, q.bupper, q.blower, F, BU, BL, flags, own)
            t3 = time.perf_counter()
            for (x, _, flag, _), (fl_py, x_py), fl in zip(ref, got, flags):
                same &= (int(flag) == fl_py == int(fl)) and (flag != 1 or np.array_equal(x, x_py))
            for k, (a, b) in zip(times, ((t0, t1), (t1, t2), (t2, t3))):
                times[k].append(1e6 * (b - a) / len(thetas))
        row = {k: statistics.median(v) for k, v in times.items()}
        row["own_setup_us"] = float(1e6 * np.median(own[:, 0]))  # DAQP's own figures, last round
        row["own_solve_us"] = float(1e6 * np.median(own[:, 1]))
        row["same_answers"] = bool(same)
        row["optimal"] = int(np.sum(flags == 1))
        doc["controllers"][name] = row
        log(f"{name}: per solve daqp.solve {row['daqp.solve']:.1f} us, ctypes {row['ctypes']:.1f} us, "
            f"compiled {row['compiled']:.1f} us (DAQP's own: setup {row['own_setup_us']:.1f} us, solve "
            f"{row['own_solve_us']:.2f} us); {row['optimal']}/{len(thetas)} optimal, "
            f"same answers: {row['same_answers']}")
    return doc


# ---------------------------------------------------------------------------- command

def _names(text: str, allowed, what: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise HPEAInputError(f"--{what}s: unknown {what} {', '.join(bad) or '(none named)'}; "
                             f"choose from {', '.join(allowed)}")
    return names


def _run_plant(args, log) -> dict:
    doc = plant_probe(_positive("steps", args.steps), _positive("repeats", args.repeats))
    log(f"plant: {doc['steps_per_s']:,.0f} steps/s (goal {GOAL_STEPS_PER_S:,}): {doc['verdict']}; "
        f"real-time factor {doc['realtime_factor']:,.0f}x")
    return doc


def _run_forms(args, log) -> dict:
    try:
        hs = tuple(int(h) for h in args.horizons.split(","))
    except ValueError:
        raise HPEAInputError(f"--horizons: comma-separated integers, got {args.horizons!r}") from None
    if min(hs) < 1:
        raise HPEAInputError(f"--horizons must be >= 1, got {args.horizons!r}")
    return forms_probe(_names(args.controllers, ("mpc1", "mpc2", "mpc3"), "controller"), hs,
                       _positive("rounds", args.rounds), log)


def _run_plan(args, log) -> dict:
    if not Path(args.spec).is_file():
        raise HPEAInputError(f"--spec: no such study file: {args.spec}")
    return plan_probe(args.spec, _positive("cases", args.cases), _positive("rounds", args.rounds), log)


def _run_conditioning(args, log) -> dict:
    return conditioning_probe(_positive("samples", args.samples), log)


def _run_daqp(args, log) -> dict:
    return daqp_probe(_names(args.controllers, ("mpc1", "mpc2", "mpc3"), "controller"),
                      _positive("samples", args.samples), _positive("rounds", args.rounds), log)


#: The probes by name (their options and help are the command line's, ``hpea bench PROBE -h``).
PROBES = {"plant": _run_plant, "forms": _run_forms, "plan": _run_plan, "conditioning": _run_conditioning,
          "daqp": _run_daqp}


def cli_probe(args) -> int:
    """``hpea bench PROBE``: run one probe and print it; with ``--json`` only its document."""
    as_json = bool(getattr(args, "json", False))
    log = (lambda m: None) if as_json else (lambda m: print(m, flush=True))
    if args.probe not in PROBES:
        raise HPEAInputError(f"unknown probe {args.probe!r}; choose from {', '.join(PROBES)}")
    doc = PROBES[args.probe](args, log)
    if as_json:
        from hpea_analysis.files import canonical_json

        print(canonical_json(doc))
    return 0
