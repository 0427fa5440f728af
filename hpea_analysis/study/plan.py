"""The plan of a study: every run with its inputs, its seed and its key.

A *case* is one point of the factor space: one value of each grid factor and one draw of each
random factor. Cases are the grid's points times ``runs`` replicates; case ``i`` draws its
random factors and its noise seed from ``numpy.random.SeedSequence([study_seed, i])`` alone, so
a case never depends on the number of workers, the order of completion or the other cases.
Every controller runs every case on the same plant and with the same noise seed (paired
comparison: the ranking compares controllers on equal terms).

A run's key is the SHA-256 of its inputs and of the code version (:func:`code_version`): a
store keyed by it never mixes results of other inputs or of other code. The code version is
the hash of the result code's source unless that source was certified to give the rows of an
older version (a refactor: :mod:`hpea_analysis.study.recertify`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hpea_analysis._sources import behaves_as, source_hash
from hpea_analysis.params import HPEAInputError, Params
from hpea_analysis.sim.scenarios import Scenario, Segment, as_reference
from hpea_analysis.study.spec import SCENARIO_FACTOR_PATTERN, Factor, NoiseSpec, StudyError, StudySpec

__all__ = ["RunInput", "plan", "draw_factor", "apply_scenario_factors", "code_version", "source_version", "run_key",
           "MAX_TRUNCATION_DRAWS"]

#: Redraws of a truncated normal before the bounds are declared unreachable.
MAX_TRUNCATION_DRAWS = 1000

_PACKAGE = Path(__file__).resolve().parents[1]
#: Folders and modules whose code can change a run's result (report, CLI, bench do not).
_RESULT_CODE = ("model", "control", "sim", "analysis/metrics.py", "params.py", "constants.py",
                "tolerances.py", "study/run.py", "study/noise.py", "study/plan.py", "_version.py")


@lru_cache(maxsize=1)
def source_version() -> str:
    """SHA-256 (first 16 hex digits) over the source of the modules a run's result depends on."""
    return source_hash(_RESULT_CODE, _PACKAGE)


@lru_cache(maxsize=1)
def code_version() -> str:
    """The version a run's key and row carry: :func:`source_version`, or the older version that
    source was certified to give the same rows as (``hpea recertify``,
    ``hpea_analysis/data/code_equivalence.toml``)."""
    return behaves_as(source_version())


@dataclass(frozen=True)
class RunInput:
    """Everything one run depends on (picklable; sent to a Dask worker).

    Parameters
    ----------
    case : int
        Case index (the factor point and replicate).
    controller : str
        Registry name.
    settings : settings object or None
        The controller's settings.
    nominal : Params
        The plant the controller is built on (its model).
    plant : Params
        The plant it runs on (the drawn parameters).
    scenario : Scenario
        The reference (scenario factors applied).
    noise : NoiseSpec
    noise_seed : tuple of int
        Entropy of the noise generator (from the case's SeedSequence).
    factors : dict
        The case's factor values (for the row and the summary).
    key : str
        SHA-256 of all of the above and the code version.
    """

    case: int
    controller: str
    settings: Any
    nominal: Params
    plant: Params
    scenario: Scenario
    noise: NoiseSpec
    noise_seed: tuple
    factors: Mapping[str, float]
    key: str = ""


def run_key(ri: RunInput, version: str | None = None) -> str:
    """SHA-256 of the run's inputs (canonical JSON) and the code version."""
    doc = {"case": ri.case, "controller": ri.controller,
           "settings": None if ri.settings is None else ri.settings.to_dict(),
           "nominal": ri.nominal.to_dict(), "plant": ri.plant.to_dict(),
           "scenario": ri.scenario.to_mapping(), "noise": ri.noise.to_dict(),
           "noise_seed": list(ri.noise_seed), "code": version or code_version()}
    blob = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()


def draw_factor(f: Factor, rng: np.random.Generator) -> float:
    """One draw of a random factor (a normal with bounds is truncated by redrawing)."""
    if f.kind == "uniform":
        return float(rng.uniform(f.lower, f.upper))
    if f.kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(f.lower), math.log(f.upper))))
    if f.kind == "normal":
        for _ in range(MAX_TRUNCATION_DRAWS):
            v = float(rng.normal(f.mean, f.sigma))
            if (math.isnan(f.lower) or v >= f.lower) and (math.isnan(f.upper) or v <= f.upper):
                return v
        raise StudyError(f"factors.{f.group}.{f.name}: no draw inside [{f.lower}, {f.upper}] in "
                         f"{MAX_TRUNCATION_DRAWS} tries")
    raise ValueError(f"not a random factor: {f.kind!r}")


def apply_scenario_factors(sc: Scenario, values: Mapping[str, float]) -> Scenario:
    """The scenario with its factors applied: ``scale`` (every position, :meth:`Scenario.scaled`),
    ``step_scale`` (step targets), ``sine<F>hz_amp_m`` (the amplitude of every sine of F Hz)."""
    out = sc
    if "scale" in values:
        out = out.scaled(values["scale"])
    segs = list(out.segments)
    for name, v in values.items():
        m = SCENARIO_FACTOR_PATTERN.match(name)
        if name == "step_scale":
            segs = [Segment(s.kind, s.duration, s.to * v, s.amplitude, s.frequency, s.label)
                    if s.kind == "step" else s for s in segs]
        elif m and m.group(2) is not None:
            freq = float(m.group(2))
            hit = [s for s in segs if s.kind == "sine" and abs(s.frequency - freq) < 1e-12]
            if not hit:
                raise StudyError(f"factors.scenario.{name}: the base scenario {sc.name!r} has no "
                                 f"{freq:g} Hz sine")
            segs = [Segment(s.kind, s.duration, s.to, v, s.frequency, s.label)
                    if s in hit else s for s in segs]
    desc = ", ".join(f"{k} = {v:.6g}" for k, v in sorted(values.items()))
    return Scenario(tuple(segs), out.start, sc.name, f"{sc.description} [{desc}]" if desc else sc.description)


def _cases(spec: StudySpec):
    grid = spec.grid_factors
    points = list(itertools.product(*[f.values for f in grid])) if grid else [()]
    i = 0
    for point in points:
        for _rep in range(spec.runs):
            ss = np.random.SeedSequence([spec.seed, i])
            draw_ss, noise_ss = ss.spawn(2)
            rng = np.random.default_rng(draw_ss)
            vals = {(f.group, f.name): v for f, v in zip(grid, point)}
            for f in spec.random_factors:
                vals[(f.group, f.name)] = draw_factor(f, rng)
            yield i, vals, tuple(int(x) for x in noise_ss.generate_state(4))
            i += 1


def plan(spec: StudySpec, version: str | None = None) -> list[RunInput]:
    """Every run of the study, case by case, controller by controller (validated: a drawn plant
    that is not a valid :class:`Params`, or a scenario that leaves the stroke, raises
    :class:`StudyError` before anything runs)."""
    from hpea_analysis.sim.loop import check_in_stroke

    version = version or code_version()
    out = []
    for i, vals, noise_seed in _cases(spec):
        scen = {n: v for (g, n), v in vals.items() if g == "scenario"}
        plant_changes = {n: v for (g, n), v in vals.items() if g == "plant"}
        try:
            plant = spec.nominal.replace(**plant_changes)
        except HPEAInputError as exc:
            raise StudyError(f"{spec.source}: case {i}: plant factors {plant_changes}: {exc}") from None
        base = spec.scenario
        if "member" in scen:  # base "matching_set": the case's member trajectory
            base = spec.members[int(scen.pop("member"))]
        sc = apply_scenario_factors(base, scen)
        try:
            check_in_stroke(as_reference(sc, plant.dt_plant), plant)
        except HPEAInputError as exc:
            raise StudyError(f"{spec.source}: case {i}: scenario factors {scen}: {exc}") from None
        factors = {f"{g}.{n}": float(v) for (g, n), v in sorted(vals.items())}
        for c in spec.controllers:
            ri = RunInput(i, c, spec.settings[c], spec.nominal, plant, sc, spec.noise, noise_seed, factors)
            out.append(RunInput(**{**ri.__dict__, "key": run_key(ri, version)}))
    return out
