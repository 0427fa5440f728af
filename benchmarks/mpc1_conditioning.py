"""MPC1's conditioning (issue 14 item 4): where the condensed Hessian's spread comes from, how far
exact changes of variables reduce it, and what each QP form and backend costs on MPC1's own QPs.

Run: ``.venv/bin/python benchmarks/mpc1_conditioning.py [--samples N]`` (about a minute).

Printed, in order:

1. the condensed Hessian's condition number and the ends of its spectrum, with the direction of
   the largest eigenvalue (all valves, every stage: the chamber-pressure mean, an integrator
   summed over the horizon) and of the smallest (F_e at the last stages, which no output of the
   horizon sees: only R1 weights it);
2. the condition number after exact changes of variables of the condensed QP: Jacobi (diagonal)
   scaling, Ruiz equilibration, a per-stage rotation of the valves onto the pressure-mean
   direction and its complement, and that rotation with the pressure-mean channel taken as
   increments of its running sum (the predicted pressure mean as a variable), each also with
   Jacobi scaling on top; with the condition number of the transformation itself (what it
   multiplies round-off by when the answer is mapped back);
3. on the paper scenario's recorded MPC1 QPs (the first ``--samples``), per form and backend:
   certified answers, PIQP/DAQP iterations (median, p95) and the guard's wall time per solve.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _cond(M) -> float:
    e = np.linalg.eigvalsh(0.5 * (M + M.T))
    return float(e[-1] / e[0])


def _jacobi(M):
    d = 1.0 / np.sqrt(np.diag(M))
    return d[:, None] * M * d[None, :], d


def conditioning(m) -> list[tuple[str, float, float]]:
    """(transformation, condition number of T' H T, condition number of T) rows."""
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
    # per stage: the valves rotated onto the pressure-mean direction b and its complement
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


def replay(n: int):
    from hpea_analysis.bench.peers import replayed_thetas
    from hpea_analysis.control.mpc import build_mpc
    from hpea_analysis.params import TABLE1

    thetas = replayed_thetas("mpc1", TABLE1, n * 0.01 + 0.05)[:n]
    out = []
    for label, kw in (("condensed, PIQP", {"formulation": "condensed"}),
                      ("sparse, PIQP", {"formulation": "sparse"}),
                      ("condensed, DAQP", {"formulation": "condensed", "backend": "daqp"})):
        from hpea_analysis.control.settings import MPC1Settings

        mp = build_mpc("mpc1", TABLE1, settings=MPC1Settings(**kw))
        q = mp.qp
        nx, nr = q.nx, q.N * q.ny
        its, ts, ok = [], [], 0
        for th in thetas:
            t0 = time.perf_counter()
            sol = mp.solve_qp(th[:nx], th[nx:nx + nr], th[nx + nr:])
            ts.append(time.perf_counter() - t0)
            ok += sol.ok
            its.append(sol.qp.iterations)
        out.append((label, ok, len(thetas), float(np.median(its)), float(np.percentile(its, 95)),
                    1e6 * float(np.median(ts))))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=300)
    args = ap.parse_args(argv)
    from hpea_analysis.control.mpc import build_mpc

    m = build_mpc("mpc1")
    ev, V = np.linalg.eigh(m.qp.H_uu)
    print(f"MPC1 condensed Hessian: condition {ev[-1] / ev[0]:.3g}, eigenvalues {ev[0]:.3g} .. {ev[-1]:.3g}")
    print("  largest five:", ", ".join(f"{e:.3g}" for e in ev[-5:][::-1]))
    top = V[:, -1].reshape(m.qp.N, m.qp.nu)
    low = V[:, 0].reshape(m.qp.N, m.qp.nu)
    print("  eigenvector of the largest, stage 0 (u_v1..u_v4, F_e):", np.round(top[0], 3))
    print("  eigenvector of the smallest: largest entries at stages",
          sorted(np.argsort(np.abs(low).max(axis=1))[-3:].tolist()), "input", int(np.abs(low).max(axis=0).argmax()))
    print("\nExact changes of variables of the condensed QP (goal: condition <= 1e6):")
    for name, c, ct in conditioning(m):
        print(f"  {name:<58s} cond(T'HT) {c:10.3g}   cond(T) {ct:10.3g}")
    print(f"\nThe paper scenario's first {args.samples} MPC1 QPs, from a fresh setup each:")
    for label, ok, n, itm, it95, us in replay(args.samples):
        print(f"  {label:<18s} certified {ok}/{n}  iterations median {itm:g} p95 {it95:g}  "
              f"{us:8.0f} us per solve (median, guard included)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
