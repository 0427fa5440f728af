"""The tuning file of ``hpea tune``: which controllers, which budget, which scenarios.

A tuning file is TOML::

    name = "tune_small"            # the tuning run's name
    description = "..."
    seed = 20261216                # every sampler seed derives from it (repeat, controller, batch)
    budget = 24                    # closed-loop evaluations (trials) per controller and repeat:
                                   # the SAME for every controller
    repeats = 3                    # independent tunings with different seeds
    parallel = 4                   # trials asked per batch of one tuning (evaluated in parallel)
    timing = "max"                 # a trial is too slow when a sample's time > T_s: "max" (the
                                   # slowest warm sample) or "p99" (its 99th percentile);
                                   # "count": counted and reported, not a constraint
    sampler = "tpe"                # "tpe" (optuna's TPESampler, default) or "cmaes" (CmaEsSampler)
    controllers = ["mpc1", "mpc2", "mpc3", "linear"]
    params = "plant.toml"          # optional: plant and Table 1 settings overrides (hpea params)

    [training]                     # the objective: mean RMSE over these scenarios [mm]
    scenarios = ["paper", "member:1"]
    time_scale = 0.1               # every duration x factor (short runs)

    [heldout]                      # evaluated before and after tuning, never tuned on
    scenarios = ["identified", "member:3"]
    time_scale = 0.1

    [space.mpc3]                   # optional: narrow a declared range, or fix a setting
    N_p = [5, 20]                  # inside the declared range (the settings class's ``tunable``)
    "Q[0]" = [1e5, 1e7]
    fixed = ["kappa"]              # stays at its Table 1 / params-file value

    [monte_carlo]                  # optional: the tuned controllers under a study's Monte Carlo
    study = "small.toml"           # a study file (relative to this file, the working directory or
                                   # studies/): its scenario, factors, noise and seed
    cases = 50                     # random draws (the study's ``runs``; x grid points if any)

Trial 0 of every tuning study is the Table 1 (or params-file) tuning of the controller's
tunable settings (``optuna.Study.enqueue_trial``), when each of its values lies inside the
search range; :func:`table1_start` says which do not (the enqueue is then skipped, never
clipped).

A scenario is ``"paper"`` (:func:`~hpea_analysis.sim.scenarios.paper_scenario`),
``"identified"`` (``scenarios/paper_identified.toml``), ``"member:K"`` (the K-th member, from 0,
of the trajectory family's matching set ``studies/paper_matching_set.toml``,
:func:`~hpea_analysis.sim.family.family_scenario`) or the path of a scenario file.

The search space of each controller is the ``tunable`` declaration of its settings class
(:mod:`hpea_analysis.control.settings`): one dimension per element of a weight, with its
scale (``log``, ``linear``, ``int``); the PI gains ``K_pp``, ``K_Ip`` of (21) are
:class:`~hpea_analysis.params.Params` fields, applied to the plant the controller is built on
and runs on. Every bad field raises :class:`TuneError` (one line, ``hpea: error: ...``, exit 2)
before anything runs.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from hpea_analysis.params import HPEAInputError, Params, read_toml
from hpea_analysis.study.spec import REPO_ROOT, StudyError, _scenario

__all__ = ["TuneError", "Dimension", "TuneSpec", "MonteCarloSpec", "load_tune", "tune_from_mapping",
           "search_space", "apply_values", "table1_start", "MATCHING_SET", "SCALES", "MAX_BUDGET",
           "TIMING_RULES", "SAMPLERS", "MAX_MC_CASES"]

#: The trajectory family's matching set: ``member:K`` scenarios.
MATCHING_SET = REPO_ROOT / "studies" / "paper_matching_set.toml"
SCALES = ("log", "linear", "int")
#: How a trial's controller-time figure is compared with T_s (see :func:`hpea_analysis.study.tune.judge`).
TIMING_RULES = ("max", "p99", "count")
#: Largest budget accepted (trials per controller and repeat).
MAX_BUDGET = 100_000
#: The optuna samplers a tuning file may name (``sampler = ...``).
SAMPLERS = ("tpe", "cmaes")
#: Largest number of Monte Carlo cases accepted (``[monte_carlo] cases``).
MAX_MC_CASES = 100_000
_PI_FIELDS = ("K_pp", "K_Ip")
_TOP = {"name", "description", "seed", "budget", "repeats", "parallel", "controllers", "params",
        "training", "heldout", "space", "timing", "sampler", "monte_carlo"}
_MEMBER = re.compile(r"^member:(\d+)$")


class TuneError(StudyError):
    """An invalid tuning file or search space (one-line message naming the field and value)."""


@dataclass(frozen=True)
class Dimension:
    """One dimension of a controller's search space.

    Parameters
    ----------
    name : str
        The optuna parameter name: the field, with ``[i]`` for an element of a tuple field.
    field : str
        The settings field (or the :class:`Params` field for the PI gains).
    index : int
        Element of a tuple field (-1: a scalar field).
    lower, upper : float
        Search interval [unit].
    scale : {"log", "linear", "int"}
    unit : str
    target : {"settings", "params"}
        Where the value goes: the controller's settings or the plant parameters (PI gains (21)).
    """

    name: str
    field: str
    index: int
    lower: float
    upper: float
    scale: str
    unit: str
    target: str

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "lower": self.lower, "upper": self.upper, "scale": self.scale,
                "unit": self.unit, "target": self.target}


def _real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _declared(controller: str, cls: type) -> list[Dimension]:
    """The dimensions a settings class declares (``cls.tunable``), checked."""
    decl = getattr(cls, "tunable", None)
    if not isinstance(decl, Mapping) or not decl:
        raise TuneError(f"controller {controller!r}: its settings class {cls.__name__} declares no "
                        "tunable settings (a class attribute tunable = {field: (lower, upper, scale)})")
    sfields = {f.name: f for f in fields(cls)}
    pfields = {f.name: f for f in fields(Params)}
    out = []
    for fname, entry in decl.items():
        if fname in sfields:
            f, target = sfields[fname], "settings"
        elif fname in _PI_FIELDS:
            f, target = pfields[fname], "params"
        else:
            raise TuneError(f"{cls.__name__}.tunable: {fname!r} is not a setting of {controller!r} "
                            f"(settings: {', '.join(sfields)}; PI gains: {', '.join(_PI_FIELDS)})")
        length = f.metadata.get("length")
        entries = entry if length else (entry,)
        if length and len(entries) != length:
            raise TuneError(f"{cls.__name__}.tunable[{fname!r}]: {len(entries)} ranges for a field of "
                            f"{length} elements")
        for i, e in enumerate(entries):
            name = f"{fname}[{i}]" if length else fname
            out.append(_dimension(name, fname, i if length else -1, e, f.metadata.get("unit", ""),
                                  target, f"{cls.__name__}.tunable[{name!r}]"))
    return out


def _dimension(name, fname, index, e, unit, target, where) -> Dimension:
    if not (isinstance(e, (tuple, list)) and len(e) in (2, 3)):
        raise TuneError(f"{where} = {e!r}: expected [lower, upper] or [lower, upper, scale]")
    lo, hi = e[0], e[1]
    scale = e[2] if len(e) == 3 else "linear"
    if scale not in SCALES:
        raise TuneError(f"{where}: scale {scale!r} is not one of {list(SCALES)}")
    if not (_real(lo) and _real(hi)):
        raise TuneError(f"{where} = {list(e)!r}: bounds must be finite numbers")
    if not lo < hi:
        raise TuneError(f"{where} = {list(e)!r}: lower must be < upper")
    if scale == "log" and not lo > 0:
        raise TuneError(f"{where} = {list(e)!r}: a log scale needs lower > 0")
    if scale == "int" and not (float(lo).is_integer() and float(hi).is_integer()):
        raise TuneError(f"{where} = {list(e)!r}: an integer setting needs integer bounds")
    if scale != "int" and lo < 0:
        raise TuneError(f"{where} = {list(e)!r}: weights and gains are >= 0")
    return Dimension(name, fname, index, float(lo), float(hi), scale, unit, target)


def search_space(controller: str, cls: type, table: Mapping[str, Any] | None = None,
                 where: str = "space") -> tuple:
    """The search space of ``controller``: its declared dimensions, narrowed and fixed by
    ``table`` (a ``[space.NAME]`` table). An unknown name, a range outside the declared one, a
    bad scale or an empty space raises :class:`TuneError`."""
    dims = {d.name: d for d in _declared(controller, cls)}
    table = dict(table or {})
    fixed = table.pop("fixed", [])
    if not isinstance(fixed, list) or not all(isinstance(x, str) for x in fixed):
        raise TuneError(f"{where}.fixed = {fixed!r}: expected a list of setting names")
    by_field = {}
    for d in dims.values():
        by_field.setdefault(d.field, []).append(d.name)
    for x in fixed:
        if x not in dims and x not in by_field:
            raise TuneError(f"{where}.fixed: {x!r} is not a tunable setting of {controller!r} "
                            f"(tunable: {', '.join(dims)})")
    drop = {n for x in fixed for n in (by_field.get(x) or [x])}
    for k, v in table.items():
        if k not in dims:
            raise TuneError(f"{where}.{k}: not a tunable setting of {controller!r} "
                            f"(tunable: {', '.join(dims)}, fixed)")
        d = dims[k]
        if not (isinstance(v, list) and len(v) in (2, 3)):
            raise TuneError(f"{where}.{k} = {v!r}: expected [lower, upper] or [lower, upper, scale]")
        e = list(v) if len(v) == 3 else [v[0], v[1], d.scale]
        nd = _dimension(k, d.field, d.index, e, d.unit, d.target, f"{where}.{k}")
        if nd.lower < d.lower or nd.upper > d.upper:
            raise TuneError(f"{where}.{k} = {v!r}: outside the declared range [{d.lower:g}, "
                            f"{d.upper:g}] {d.unit} ({cls.__name__}.tunable)")
        dims[k] = nd
    out = tuple(d for n, d in dims.items() if n not in drop)
    if not out:
        raise TuneError(f"{where}: every tunable setting of {controller!r} is fixed: nothing to tune")
    return out


def apply_values(settings, params: Params, space: tuple, values: Mapping[str, Any]):
    """``(settings, params)`` with the trial's ``values`` (optuna parameter name -> value) put in
    (validated by the settings class and :class:`Params`)."""
    s_changes: dict[str, Any] = {}
    p_changes: dict[str, Any] = {}
    for d in space:
        if d.name not in values:
            continue
        v = int(values[d.name]) if d.scale == "int" else float(values[d.name])
        if d.target == "params":
            p_changes[d.field] = v
        elif d.index < 0:
            s_changes[d.field] = v
        else:
            cur = list(s_changes.get(d.field, getattr(settings, d.field)))
            cur[d.index] = v
            s_changes[d.field] = tuple(cur)
    return (settings.replace(**s_changes) if s_changes else settings,
            params.replace(**p_changes) if p_changes else params)


def table1_start(settings, params: Params, space: tuple) -> tuple[dict[str, Any], list[str]]:
    """The values of ``settings`` and ``params`` (Table 1's, or a params file's) for the
    dimensions of ``space`` (optuna parameter name -> value) and the list of those outside their
    search range (``"N_p = 15 outside [5, 10] samples"``; empty: the start can be enqueued)."""
    values: dict[str, Any] = {}
    outside = []
    for d in space:
        v = getattr(params if d.target == "params" else settings, d.field)
        v = v[d.index] if d.index >= 0 else v
        values[d.name] = int(v) if d.scale == "int" else float(v)
        if not d.lower <= values[d.name] <= d.upper:
            outside.append(f"{d.name} = {values[d.name]:g} outside [{d.lower:g}, {d.upper:g}]"
                           + (f" {d.unit}" if d.unit else ""))
    return values, outside


@dataclass(frozen=True)
class MonteCarloSpec:
    """The ``[monte_carlo]`` table: the tuned controllers run through a study's plan.

    Parameters
    ----------
    study_file : str
        The study file as written in the tuning file.
    study : StudySpec
        The validated study (its scenario, factors, noise, seed; ``runs`` = ``cases``). Its
        controllers, nominal plant and settings are replaced per variant by the tuning's.
    cases : int
        Random draws (the study's ``runs``; times the grid points of a grid factor).
    """

    study_file: str
    study: Any
    cases: int

    def to_dict(self) -> dict[str, Any]:
        return {"study": self.study_file, "cases": self.cases, "study_name": self.study.name,
                "study_seed": self.study.seed, "scenario": self.study.scenario.to_mapping(),
                "factors": [f.to_dict() for f in self.study.factors],
                "noise": self.study.noise.to_dict()}


@dataclass(frozen=True)
class TuneSpec:
    """A validated tuning file (see the module docstring)."""

    name: str
    description: str
    seed: int
    budget: int
    repeats: int
    parallel: int
    controllers: tuple
    nominal: Params
    settings: Mapping[str, Any]
    spaces: Mapping[str, tuple]
    training: tuple
    heldout: tuple
    training_time_scale: float
    heldout_time_scale: float
    timing_rule: str = "max"
    source: str = ""
    sampler: str = "tpe"
    monte_carlo: MonteCarloSpec | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "seed": self.seed,
                "budget": self.budget, "repeats": self.repeats, "parallel": self.parallel,
                "controllers": list(self.controllers),
                "settings": {c: s.to_dict() for c, s in self.settings.items()},
                "nominal": self.nominal.to_dict(),
                "spaces": {c: [d.to_dict() for d in sp] for c, sp in self.spaces.items()},
                "training": [sc.to_mapping() for sc in self.training],
                "heldout": [sc.to_mapping() for sc in self.heldout],
                "training_time_scale": self.training_time_scale,
                "heldout_time_scale": self.heldout_time_scale, "timing": self.timing_rule,
                "sampler": self.sampler,
                "monte_carlo": None if self.monte_carlo is None else self.monte_carlo.to_dict()}


def load_tune(path: str | Path) -> TuneSpec:
    """Read and validate a tuning file (:class:`TuneError` on any bad field)."""
    path = Path(path)
    data = read_toml(path, TuneError, "tuning file")
    return tune_from_mapping(data, origin=str(path), folder=path.parent)


def _int(data, key, default, lo, hi, err):
    v = data.get(key, default)
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise err(f"{key} = {v!r}: expected an integer in [{lo}, {hi}]")
    return int(v)


def _member(k: int, err):
    from hpea_analysis.sim.family import FAMILY_PARAMETERS, family_scenario

    members = read_toml(MATCHING_SET, TuneError, "matching set").get("member", [])
    if not k < len(members):
        raise err(f"member:{k}: the matching set {MATCHING_SET.name} has {len(members)} members "
                  f"(member:0 .. member:{len(members) - 1})")
    theta = {n: members[k][n] for n in FAMILY_PARAMETERS}
    return family_scenario(theta, name=f"member:{k}")


def _scenarios(data, key, folder, err, params):
    from hpea_analysis.sim.loop import check_in_stroke
    from hpea_analysis.sim.scenarios import Scenario, as_reference

    tab = data.get(key)
    if not isinstance(tab, Mapping):
        raise err(f"[{key}]: expected a table with scenarios = [...] (and time_scale)")
    for k in tab:
        if k not in ("scenarios", "time_scale"):
            raise err(f"{key}.{k}: unknown key (keys: scenarios, time_scale)")
    names = tab.get("scenarios")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise err(f"{key}.scenarios = {names!r}: expected a non-empty list of names "
                  "('paper', 'identified', 'member:K' or a scenario file)")
    ts = tab.get("time_scale", 1.0)
    if not (_real(ts) and ts > 0):
        raise err(f"{key}.time_scale = {ts!r}: expected a positive number")
    out = []
    for n in names:
        m = _MEMBER.match(n)
        if m:
            sc = _member(int(m.group(1)), lambda msg: err(f"{key}.scenarios: {msg}"))
            if ts != 1.0:
                sc = sc.time_scaled(float(ts))
        else:
            sc, _ = _scenario({"base": n, "time_scale": ts}, folder,
                              lambda msg: err(f"{key}.scenarios: {n!r}: {msg}"))
        try:
            check_in_stroke(as_reference(sc, params.dt_plant), params)
        except HPEAInputError as exc:
            raise err(f"{key}.scenarios: {n!r}: {exc}") from None
        out.append(Scenario(sc.segments, sc.start, n, sc.description))
    return tuple(out), float(ts)


def tune_from_mapping(data: Mapping[str, Any], origin: str = "tune",
                      folder: Path | None = None) -> TuneSpec:
    """Validate a tuning document (see the module docstring for its form)."""
    from hpea_analysis.study.spec import config_and_controllers, header_fields

    folder = Path(".") if folder is None else folder

    def err(msg):
        return TuneError(f"{origin}: {msg}")

    name, description, seed = header_fields(data, origin, _TOP, err)
    if "budget" not in data:
        raise err("budget: required (closed-loop evaluations per controller and repeat)")
    budget = _int(data, "budget", None, 1, MAX_BUDGET, err)
    repeats = _int(data, "repeats", 3, 1, 100, err)
    parallel = _int(data, "parallel", 4, 1, 1000, err)
    timing = data.get("timing", "max")
    if timing not in TIMING_RULES:
        raise err(f"timing = {timing!r}: expected one of {list(TIMING_RULES)}")

    sampler = data.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise err(f"sampler = {sampler!r}: expected one of {list(SAMPLERS)}")
    if sampler == "cmaes":
        import importlib.util

        if importlib.util.find_spec("cmaes") is None:  # optuna's CmaEsSampler imports it lazily
            raise err("sampler = 'cmaes': needs the package cmaes (pip install 'cmaes>=0.13.1')")

    config, ctrls, known = config_and_controllers(data, folder, err)
    space_tab = data.get("space", {})
    if not isinstance(space_tab, Mapping):
        raise err(f"space = {space_tab!r}: expected tables [space.NAME]")
    for c in space_tab:
        if c not in ctrls:
            raise err(f"space.{c}: {c!r} is not one of the controllers {ctrls}")
    settings, spaces = {}, {}
    for c in ctrls:
        if c not in known:
            raise err(f"controllers: unknown controller {c!r} (registered: {', '.join(known)})")
        s = config.settings.get(c)
        if s is None:
            raise err(f"controllers: {c!r} has no settings class: nothing to tune")
        table = space_tab.get(c, {})
        if not isinstance(table, Mapping):
            raise err(f"space.{c} = {table!r}: expected a table")
        try:
            spaces[c] = search_space(c, type(s), table, where=f"space.{c}")
        except TuneError as exc:
            raise err(str(exc)) from None
        settings[c] = s

    training, ts_train = _scenarios(data, "training", folder, err, config.params)
    heldout, ts_held = _scenarios(data, "heldout", folder, err, config.params)
    train_keys = {repr(sc.to_mapping()["segment"]) for sc in training}
    for sc in heldout:
        if repr(sc.to_mapping()["segment"]) in train_keys:
            raise err(f"heldout.scenarios: {sc.name!r} is also a training scenario (held-out "
                      "scenarios must be ones the tuning never saw)")
    mc = _monte_carlo(data, folder, err, config.params, ctrls[0])
    return TuneSpec(name=name, description=description, seed=int(seed), budget=budget,
                    repeats=repeats, parallel=parallel, controllers=tuple(ctrls),
                    nominal=config.params, settings=settings, spaces=spaces, training=training,
                    heldout=heldout, training_time_scale=ts_train, heldout_time_scale=ts_held,
                    timing_rule=timing, source=origin, sampler=sampler, monte_carlo=mc)


def _monte_carlo(data, folder, err, nominal: Params, controller: str) -> MonteCarloSpec | None:
    """The ``[monte_carlo]`` table, validated: the study file (every bad field of it named), its
    nominal plant equal to the tuning's, and its plan of ``cases`` (every drawn plant valid and
    every scenario in the stroke) before anything runs."""
    from dataclasses import replace

    from hpea_analysis.study.plan import plan
    from hpea_analysis.study.spec import StudyError, _resolve, load_study

    if "monte_carlo" not in data:
        return None
    tab = data["monte_carlo"]
    if not isinstance(tab, Mapping):
        raise err(f"monte_carlo = {tab!r}: expected a table [monte_carlo] with study and cases")
    for k in tab:
        if k not in ("study", "cases"):
            raise err(f"monte_carlo.{k}: unknown key (keys: cases, study)")
    path = tab.get("study")
    if not isinstance(path, str) or not path:
        raise err(f"monte_carlo.study = {path!r}: expected the path of a study file")
    cases = tab.get("cases")
    if not isinstance(cases, int) or isinstance(cases, bool) or not 1 <= cases <= MAX_MC_CASES:
        raise err(f"monte_carlo.cases = {cases!r}: expected an integer in [1, {MAX_MC_CASES}]")
    resolved = _resolve(path, folder)
    if not resolved.is_file():
        raise err(f"monte_carlo.study = {path!r}: no such file")
    try:
        study = load_study(resolved)
    except StudyError as exc:
        raise err(f"monte_carlo.study: {exc}") from None
    if study.nominal != nominal:
        diff = sorted(k for k, v in study.nominal.to_dict().items() if nominal.to_dict().get(k) != v)
        raise err(f"monte_carlo.study = {path!r}: its nominal plant differs from the tuning's in "
                  f"{', '.join(diff)} (the tuned controllers are evaluated on the tuning's plant: "
                  "give both files the same params)")
    study = replace(study, runs=cases)
    try:  # the plan of one controller: every case valid before anything runs
        plan(replace(study, controllers=(controller,),
                     settings={controller: study.settings.get(controller)}))
    except StudyError as exc:
        raise err(f"monte_carlo.study: {exc}") from None
    return MonteCarloSpec(study_file=path, study=study, cases=cases)
