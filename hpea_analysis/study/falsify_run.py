"""One falsification trial on a worker: a pure function of its :class:`TrialInput` -> one row.

The trial's run is the run ``hpea simulate`` replays from its counterexample files: the
controller is built for the drawn plant with the nominal model mass and friction
(:func:`~hpea_analysis.control.settings.nominal_model_settings`), its measurements pass through
the drawn sensor noise (:mod:`hpea_analysis.study.noise`, the noise file's seed), and the
robustness of every requirement is monitored on the run (:mod:`hpea_analysis.analysis.requirements`).
:func:`load_noise` reads the noise file ``hpea simulate --noise`` takes.
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from hpea_analysis.params import HPEAInputError, Params, read_toml
from hpea_analysis.study.spec import NoiseSpec

__all__ = ["TrialInput", "run_trial", "run_trials", "load_noise", "noise_toml", "NoiseFileError",
           "trial_code_version"]


class NoiseFileError(HPEAInputError):
    """A sensor-noise file is invalid (one line naming the file and the field)."""


@dataclass(frozen=True)
class TrialInput:
    """Everything one trial depends on (picklable; sent to a Dask worker).

    ``theta`` is the reference family member, ``plant`` the drawn plant, ``settings`` the
    controller's settings (nominal model mass and friction already applied), ``noise`` and
    ``noise_seed`` its sensors, ``values`` the searched coordinates (for the row).
    """

    key: str
    controller: str
    search: str
    number: int
    theta: Mapping[str, float]
    plant: Params
    settings: Any
    noise: NoiseSpec
    noise_seed: tuple
    requirements: Any
    values: Mapping[str, float]


def trial_code_version() -> str:
    """The study code version and the monitor's and this module's source (a trial's result
    depends on all three)."""
    from hpea_analysis._sources import source_hash
    from hpea_analysis.study.plan import code_version

    return code_version() + source_hash(("analysis/requirements.py", "study/falsify_run.py"))[:8]


def run_trial(ti: TrialInput) -> dict:
    """Run ``ti``: ``{"key", "case", "controller", "factors", "row", "timing"}`` (the study
    store's row form). An exception inside the run is recorded in the row, never raised."""
    from hpea_analysis.analysis.metrics import rmse_mm
    from hpea_analysis.analysis.requirements import robustness
    from hpea_analysis.control.registry import build
    from hpea_analysis.model.plant import Plant
    from hpea_analysis.sim.family import family_scenario
    from hpea_analysis.sim.loop import SimOptions, simulate
    from hpea_analysis.study.noise import with_noise

    t0 = time.perf_counter()
    try:
        scenario = family_scenario(ti.theta, name=f"falsify_{ti.controller}_{ti.search}_{ti.number}")
        ctrl = with_noise(build(ti.controller, ti.plant, ti.settings), ti.noise, ti.noise_seed, ti.plant)
        result = simulate(Plant(ti.plant), ctrl, scenario, SimOptions())
        rob = robustness(result, ti.requirements)
        row = {"robustness": rob, "vacuous": sorted(k for k, v in rob.items() if v == math.inf),
               "rmse_mm": rmse_mm(result) if result.n_steps else math.nan,
               "completed": bool(result.completed), "abort_reason": result.abort_reason, "error": ""}
    except Exception as exc:  # counted and stored, never hidden
        row = {"robustness": {}, "vacuous": [], "completed": False, "abort_reason": "exception",
               "error": f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3)!s}"}
    return {"key": ti.key, "case": ti.number, "controller": ti.controller,
            "factors": {"search": ti.search, "number": ti.number, **ti.values},
            "row": row, "timing": {"wall_s": time.perf_counter() - t0}}


def run_trials(batch: list) -> tuple[str, list[dict]]:
    """:func:`run_trial` over a batch (one Dask task), with the worker's code version."""
    return trial_code_version(), [run_trial(ti) for ti in batch]


def noise_toml(noise: NoiseSpec, seed) -> dict:
    """The noise file's document (inverse of :func:`load_noise`)."""
    return {"seed": [int(s) for s in seed], "noise": noise.to_dict()}


def load_noise(path: str | Path) -> tuple[NoiseSpec, tuple]:
    """Read a sensor-noise file: ``seed = [..]`` (the generator's entropy) and a ``[noise]``
    table of :class:`~hpea_analysis.study.spec.NoiseSpec` fields."""
    path = Path(path)
    data = read_toml(path, NoiseFileError, "noise file")
    for k in data:
        if k not in ("seed", "noise"):
            raise NoiseFileError(f"{path}: unknown key {k!r} (keys: noise, seed)")
    seed = data.get("seed")
    if not (isinstance(seed, list) and seed and all(isinstance(s, int) and not isinstance(s, bool)
                                                    and s >= 0 for s in seed)):
        raise NoiseFileError(f"{path}: seed = {seed!r}: expected a list of integers >= 0")
    tab = data.get("noise", {})
    if not isinstance(tab, Mapping):
        raise NoiseFileError(f"{path}: noise = {tab!r}: expected a table [noise]")
    names = {f.name for f in fields(NoiseSpec)}
    out = {}
    for k, v in tab.items():
        if k not in names:
            raise NoiseFileError(f"{path}: noise.{k}: unknown key (keys: {', '.join(sorted(names))})")
        if k == "delay_samples":
            if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 100):
                raise NoiseFileError(f"{path}: noise.delay_samples = {v!r}: expected an integer in [0, 100]")
            out[k] = int(v)
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0:
            out[k] = float(v)
        else:
            raise NoiseFileError(f"{path}: noise.{k} = {v!r}: expected a finite number >= 0")
    return NoiseSpec(**out), tuple(seed)
