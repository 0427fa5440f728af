"""The plant alone: steps per second on one core (``hpea bench plant`` prints it)."""

from __future__ import annotations

import numpy as np

from hpea_analysis.analysis import plant_checks as PC

__all__ = ["plant_throughput"]


def plant_throughput(p, steps: int = 200_000, repeats: int = 5) -> dict:
    """Plant steps per second on one core (median of ``repeats``), valves cycling."""
    import time

    from hpea_analysis.model.plant import Plant, equilibrium_state

    pl = Plant(p)
    U = PC.valve_pattern(steps, period=400, seed=0)
    x0 = equilibrium_state(p)
    pl.run(x0, U[:10])  # compile / warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        pl.run(x0, U)
        times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    return {"steps": steps, "repeats": repeats, "median_s": med, "steps_per_s": steps / med,
            "realtime_factor": steps * p.dt_plant / med}
