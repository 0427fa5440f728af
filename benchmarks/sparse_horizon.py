"""Per-sample controller time against the horizon, condensed against sparse, interleaved (issue 14
item 5: before/after figures from one run on one machine).

Run: ``.venv/bin/python benchmarks/sparse_horizon.py [--rounds 3] [--horizons 15,30,60,120]``.

For each MPC and horizon, the closed loop of ``hpea bench``'s growth scenario
(:func:`hpea_analysis.bench.horizon.growth_scenario`: rest, then a 50 mm step) runs once in the
condensed and once in the sparse form, alternating the order round by round; the figure is the
median over the rounds of each run's median per-sample time (the loop's own timing of ``step``,
measurement to command). Printed per horizon: both medians and their ratio, and per form the
ratio of N_p = 120 to N_p = 15 (the issue's goal: within 10x); with every run's solver failures
and fallbacks (0 expected).
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv=None) -> int:
    from hpea_analysis.bench.horizon import growth_scenario
    from hpea_analysis.control.settings import default_settings_for
    from hpea_analysis.params import TABLE1
    from hpea_analysis.sim.loop import SimOptions, run

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--horizons", default="15,30,60,120")
    ap.add_argument("--controllers", default="mpc1,mpc2,mpc3")
    args = ap.parse_args(argv)
    hs = [int(h) for h in args.horizons.split(",")]
    sc = growth_scenario()
    forms = ("condensed", "sparse")
    for name in args.controllers.split(","):
        med = {f: {} for f in forms}
        bad = 0
        for h in hs:
            per = {f: [] for f in forms}
            for k in range(args.rounds):
                for f in (forms if k % 2 == 0 else forms[::-1]):
                    s = default_settings_for(name).replace(N_p=h, formulation=f)
                    r = run(name, sc, TABLE1, SimOptions(), s)
                    per[f].append(float(np.median(np.asarray(r.calc_ns, float))) / 1e3)
                    bad += int(r.counters.get("solver_failures", 0)) + int(r.counters.get("fallbacks", 0))
            for f in forms:
                med[f][h] = float(np.median(per[f]))
            print(f"{name} N_p = {h:4d}: condensed {med['condensed'][h]:9.1f} us  sparse {med['sparse'][h]:9.1f} us"
                  f"  condensed / sparse {med['condensed'][h] / med['sparse'][h]:6.2f}", flush=True)
        if 15 in hs and 120 in hs:
            c, s = med["condensed"], med["sparse"]
            print(f"{name}: N_p 120 over 15: condensed {c[120] / c[15]:.1f}x, sparse {s[120] / s[15]:.1f}x, "
                  f"default (auto: condensed at 15, sparse at 120) {s[120] / c[15]:.1f}x; "
                  f"solver failures + fallbacks over all runs: {bad}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
