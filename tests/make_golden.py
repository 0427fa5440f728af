"""Write the golden closed-loop runs hpea_analysis/data/golden/<controller>.npz (V23); run by ``make golden``.

Each file holds the per-plant-step signals of a short seeded run (``golden_scenario()``, 0.6 s,
Table 1 parameters) and, for each signal, the absolute tolerance ``tol_<signal>`` that
tests/test_golden.py applies. The tolerance comes from the solver's accuracy, measured:

* for an MPC, the run is repeated with the QP solved to much tighter tolerances
  (``eps_abs = 1e-11``, ``eps_rel = 1e-12`` instead of PIQP's 1e-8 / 1e-9 defaults); the largest
  difference between the two runs is what the solver's accuracy alone does to the closed loop.
  The tolerance is ``SPREAD_MARGIN`` times that, and never below the floating-point floor;
* the linear controller has no solver: its run is fixed arithmetic, so only the floor applies;
* for every controller, the run is repeated with the load mass changed by a few units in the
  last place (:data:`ROUNDOFF_PROBES`, relative 1e-15): what last-digit differences of libm,
  BLAS or the CPU's vector unit do to this closed loop. MPC1's QP (condition 5.3e9) amplifies
  them far beyond the floor: on 2026-12-22 its file, written on another machine, differed on
  this one (AMD EPYC) by up to 34x its tolerance then (u_v 2.6e-8, P_A 1.5e-3 Pa), and these
  probes moved the same signals by 2.2e-8 - 3.2e-8 and 1.0e-3 - 1.6e-3 Pa: the same size.
  The tolerance is ``SPREAD_MARGIN`` times the largest spread of all probes.

The floor, ``FLOAT_FLOOR`` times the signal's largest magnitude, absorbs last-digit differences
of libm/BLAS between machines. No pickles: metadata is a JSON string, with the plant's
``params_hash`` and the controller's settings (Table 1).

``python -m tests.make_golden --update-meta`` rewrites only the metadata of the existing files
(after a change of the *shape* of the inputs, e.g. issue 9's split of the controller settings
out of Params): the stored signals and tolerances are kept as they are.
"""

from __future__ import annotations

import json
import platform
import sys
from dataclasses import replace

import numpy as np

from hpea_analysis.params import TABLE1, params_hash
from hpea_analysis.sim.scenarios import scenario_to_toml
from hpea_analysis.control.registry import CONTROLLER_NAMES
from hpea_analysis.control.settings import default_settings_for
from hpea_analysis.sim.golden import GOLDEN_DIR, GOLDEN_SIGNALS, golden_scenario
from hpea_analysis.sim.loop import run

#: Margin on the measured solver-accuracy spread (the spread is one sample of a random-like
#: quantity; 10x keeps a rerun on another machine inside it).
SPREAD_MARGIN = 10.0
#: Relative floating-point floor (libm/BLAS last digits over a 1200-step run).
FLOAT_FLOOR = 1e-9
#: Tight PIQP tolerances of the reference re-solve.
TIGHT = {"eps_abs": 1e-11, "eps_rel": 1e-12}
#: Relative changes of the load mass m_L of the round-off probes (module docstring).
ROUNDOFF_PROBES = (1e-15, -1e-15, 4e-15)


def _versions() -> dict:
    import numba
    import piqp

    return {"python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "piqp": getattr(piqp, "__version__", "?"),
            "machine": platform.machine()}


def make(name: str) -> dict:
    sc = golden_scenario()
    r = run(name, sc, TABLE1)
    if not r.completed:
        raise RuntimeError(f"{name}: golden run did not complete: {r.abort_reason}")
    probes = [run(name, sc, TABLE1, **TIGHT)] if name != "linear" else []
    probes += [run(name, sc, replace(TABLE1, m_L=TABLE1.m_L * (1.0 + rel))) for rel in ROUNDOFF_PROBES]
    data: dict[str, np.ndarray] = {}
    tol_info = {}
    for sig in GOLDEN_SIGNALS:
        a = np.asarray(getattr(r, sig), dtype=float)
        data[sig] = a
        finite = a[np.isfinite(a)]
        scale = float(np.max(np.abs(finite))) if finite.size else 0.0
        floor = FLOAT_FLOOR * max(scale, 1e-300)
        spread = 0.0
        for pr in probes:
            d = np.abs(a - np.asarray(getattr(pr, sig), dtype=float))
            d = d[np.isfinite(d)]
            spread = max(spread, float(np.max(d)) if d.size else 0.0)
        tol = max(SPREAD_MARGIN * spread, floor)
        data[f"tol_{sig}"] = np.array(tol)
        tol_info[sig] = {"spread": spread, "floor": floor, "tol": tol}
    meta = {"controller": name, "params_hash": params_hash(TABLE1),
            "settings": default_settings_for(name).to_dict(), "scenario_toml": scenario_to_toml(sc),
            "n_steps": r.n_steps, "versions": _versions(),
            # wall-clock counts (budget overruns) left out: the file is a pure function of the run
            "counters": {k: v for k, v in r.counters.items() if "budget" not in k},
            "tolerance": {"rule": f"max({SPREAD_MARGIN} x max |run - probe| over the probes, "
                                  f"{FLOAT_FLOOR} x max|signal|)",
                          "tight_settings": TIGHT if name != "linear" else None,
                          "roundoff_probes_m_L_rel": list(ROUNDOFF_PROBES), "signals": tol_info},
            "written_by": "python -m tests.make_golden"}
    data["meta"] = np.array(json.dumps(meta, sort_keys=True, default=float))
    GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
    np.savez(GOLDEN_DIR / f"{name}.npz", **data)
    return meta


def update_meta(name: str) -> dict:
    """Rewrite the inputs' description (params_hash, settings) of an existing file; every
    array is written back unchanged."""
    path = GOLDEN_DIR / f"{name}.npz"
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    meta["params_hash"] = params_hash(TABLE1)
    meta["settings"] = default_settings_for(name).to_dict()
    data["meta"] = np.array(json.dumps(meta, sort_keys=True, default=float))
    np.savez(path, **data)
    return meta


def main(argv=None) -> int:
    args = list(argv if argv else sys.argv[1:])
    if "--update-meta" in args:
        args.remove("--update-meta")
        for name in args or CONTROLLER_NAMES:
            update_meta(name)
            print(f"{name}: metadata updated in {GOLDEN_DIR / (name + '.npz')}")
        return 0
    names = args or CONTROLLER_NAMES
    for name in names:
        meta = make(name)
        worst = {s: f"{v['tol']:.3g}" for s, v in meta["tolerance"]["signals"].items()}
        print(f"{name}: {meta['n_steps']} steps -> {GOLDEN_DIR / (name + '.npz')}; tolerances {worst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
