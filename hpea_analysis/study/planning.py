"""A study's plan made cheaply per case, with progress, and checked against the run limits.

:func:`fast_plan` returns exactly what :func:`hpea_analysis.study.plan.plan` returns (the same
runs, in the same order, with the same keys: ``tests/test_engine_faults.py`` compares them) at a
fraction of its cost per case. It lives outside ``plan.py`` because that module is part of the
code version of every stored result (``_RESULT_CODE``): a faster plan must not make every
shipped study stale. Where the time went (``runs = 1000`` of ``studies/monte_carlo.toml``,
cProfile, 2026-12-23, on a loaded 2-core machine: 12 ms per case): 55 % sampling each case's
whole reference to check the stroke, 32 % the keys (each of the four controllers' runs dumping
the same plant and scenario to JSON again), 8 % the plant's validation.

* The stroke check. A case whose only scenario factor is ``scale`` (every position times the
  factor, :meth:`Scenario.scaled`) has ``max |x_d|`` equal to ``|scale|`` times its unscaled
  scenario's, up to rounding: the base is sampled once, and a case clearly inside the stroke
  (by a relative margin of :data:`STROKE_MARGIN`, far above rounding) passes without sampling;
  any other case (near or beyond the stroke, or with other scenario factors) is checked in full
  as :func:`~hpea_analysis.study.plan.plan` does, so the same message is raised.
* The keys. ``json.dumps(doc, sort_keys=True)`` of a dict is the concatenation of its sorted
  items' dumps: the nominal plant, the settings and the noise are dumped once per study, the
  case's plant and scenario once per case, and each run only adds its controller.

:func:`check_limits` applies :mod:`hpea_analysis.sim.limits` (as ``hpea simulate`` does) to
every distinct (controller, settings, duration, plant step) of the plan before anything runs.
"""

from __future__ import annotations

import hashlib
import json
import time
from contextlib import contextmanager
from functools import lru_cache

from hpea_analysis import params as params_module
from hpea_analysis.params import HPEAInputError
from hpea_analysis.sim.scenarios import as_reference
from hpea_analysis.study.plan import RunInput, _cases, apply_scenario_factors, code_version
from hpea_analysis.study.spec import StudyError, StudySpec

__all__ = ["fast_plan", "check_limits", "STROKE_MARGIN", "PROGRESS_EVERY_S"]

#: Relative margin below the half stroke under which a scaled case passes without sampling.
STROKE_MARGIN = 1e-6
#: Seconds between two progress lines while planning.
PROGRESS_EVERY_S = 5.0
#: Cases from which planning announces itself before its first progress line.
LARGE_PLAN_CASES = 10_000


def _dump(o) -> str:
    return json.dumps(o, sort_keys=True, separators=(",", ":"), default=str)


@lru_cache(maxsize=64)
def _name(k: str) -> str:
    return json.dumps(k)


def _key(prefix_items: dict[str, str]) -> str:
    body = ",".join(f"{_name(k)}:{v}" for k, v in sorted(prefix_items.items()))
    return hashlib.sha256(("{" + body + "}").encode()).hexdigest()


@contextmanager
def _physics_checked_once():
    """While planning, :func:`hpea_analysis.params._check_physics` (1,001 points of the orifice
    fit (7) per plant, most of a case's cost) runs once per distinct ``(K, lambda_1..7)``, the
    only fields it reads; a study rarely draws them. Its errors are unchanged."""
    original = params_module._check_physics
    seen: set = set()

    def once(p):
        k = (p.K,) + tuple(getattr(p, f"lambda_{j}") for j in range(1, 8))
        if k not in seen:
            original(p)  # raises for an invalid plant: then nothing is remembered
            seen.add(k)

    params_module._check_physics = once
    try:
        yield
    finally:
        params_module._check_physics = original


def fast_plan(spec: StudySpec, log=None, version: str | None = None) -> list[RunInput]:
    """:func:`hpea_analysis.study.plan.plan` of ``spec``, cheaper per case (module docstring);
    a line to ``log`` every :data:`PROGRESS_EVERY_S` seconds of planning. ``version``: the
    code version in the keys (default the current one; another to find an older plan's rows)."""
    with _physics_checked_once():
        return _fast_plan(spec, log, version or code_version())


def _fast_plan(spec: StudySpec, log, version: str) -> list[RunInput]:
    from hpea_analysis.sim.loop import check_in_stroke

    n_cases = spec.runs * max(1, _grid_points(spec))
    fixed = {"code": _dump(version), "noise": _dump(spec.noise.to_dict()),
             "nominal": _dump(spec.nominal.to_dict())}
    per_controller = {c: {"controller": _dump(c),
                          "settings": _dump(None if spec.settings[c] is None else spec.settings[c].to_dict())}
                      for c in spec.controllers}
    base_extent: dict = {}  # (member, dt_plant) -> (max |x_d|, |rest|) of the unscaled scenario
    t0 = last = time.perf_counter()
    if log is not None and n_cases >= LARGE_PLAN_CASES:
        log(f"study {spec.name}: planning {n_cases:,} cases x {len(spec.controllers)} controllers "
            f"(a line every {PROGRESS_EVERY_S:g} s)")
    out = []
    for i, vals, noise_seed in _cases(spec):
        scen = {n: v for (g, n), v in vals.items() if g == "scenario"}
        plant_changes = {n: v for (g, n), v in vals.items() if g == "plant"}
        try:
            plant = spec.nominal.replace(**plant_changes)
        except HPEAInputError as exc:
            raise StudyError(f"{spec.source}: case {i}: plant factors {plant_changes}: {exc}") from None
        base = spec.scenario
        member = None
        if "member" in scen:
            member = int(scen.pop("member"))
            base = spec.members[member]
        sc = apply_scenario_factors(base, scen)
        half = 0.5 * plant.L_S
        quick = False
        if set(scen) <= {"scale"}:
            ek = (member, plant.dt_plant)
            if ek not in base_extent:
                try:
                    ref = as_reference(base, plant.dt_plant)
                    base_extent[ek] = (ref.max_abs_position(), abs(float(ref.rest_position)))
                except HPEAInputError:
                    base_extent[ek] = None
            ext = base_extent[ek]
            if ext is not None:
                f = abs(float(scen.get("scale", 1.0)))
                lim = half * (1.0 - STROKE_MARGIN)
                quick = f * ext[0] <= lim and f * ext[1] <= lim
        if not quick:
            try:
                check_in_stroke(as_reference(sc, plant.dt_plant), plant)
            except HPEAInputError as exc:
                raise StudyError(f"{spec.source}: case {i}: scenario factors {scen}: {exc}") from None
        factors = {f"{g}.{n}": float(v) for (g, n), v in sorted(vals.items())}
        case_items = {**fixed, "case": _dump(i), "plant": _dump(plant.to_dict()),
                      "scenario": _dump(sc.to_mapping()), "noise_seed": _dump(list(noise_seed))}
        for c in spec.controllers:
            key = _key({**case_items, **per_controller[c]})
            out.append(RunInput(i, c, spec.settings[c], spec.nominal, plant, sc, spec.noise,
                                noise_seed, factors, key))
        now = time.perf_counter()
        if log is not None and now - last >= PROGRESS_EVERY_S:
            last = now
            done = i + 1
            rate = done / (now - t0)
            log(f"study {spec.name}: planning: {done:,} of {n_cases:,} cases "
                f"({rate:,.0f} cases/s, about {(n_cases - done) / rate:,.0f} s left)")
    return out


def _grid_points(spec: StudySpec) -> int:
    n = 1
    for f in spec.grid_factors:
        n *= len(f.values)
    return n


def check_limits(spec: StudySpec, runs: list[RunInput]) -> list[str]:
    """Apply :func:`hpea_analysis.sim.limits.check_run` to every distinct (controller,
    settings, duration, plant step) of ``runs``: the warnings (each once), or
    :class:`StudyError` naming the study file, the controller and the field."""
    from hpea_analysis.sim.limits import check_run

    seen: set = set()
    warnings: list[str] = []
    for ri in runs:
        settings = ri.settings
        k = (ri.controller, id(settings), ri.scenario.duration, ri.plant.dt_plant)
        if k in seen:
            continue
        seen.add(k)
        if settings is None:
            continue
        try:
            _, w = check_run(ri.scenario.duration, ri.plant.dt_plant, settings, ri.controller,
                             False, f"case {ri.case}")
        except HPEAInputError as exc:
            raise StudyError(f"{spec.source}: {exc} (settings of {ri.controller})") from None
        warnings += [x for x in w if x not in warnings]
    return warnings
