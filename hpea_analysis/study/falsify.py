"""Falsification of closed-loop requirements (``hpea falsify SPEC.toml --out DIR``).

For every controller and every requirement of the spec, one search (optuna, seeded) over the
reference family's parameters (:mod:`hpea_analysis.sim.family`), the plant's uncertain
parameters and the sensor noise for the run of lowest robustness of that requirement, within a
stated budget of closed-loop runs per search. Every run is monitored for every requirement
(:func:`hpea_analysis.analysis.requirements.robustness`), so the smallest robustness of a
requirement is taken over all the controller's runs, whichever search asked for them.

Runs go to Dask (an embedded ``LocalCluster`` by default, ``--scheduler ADDRESS``) in batches
of ``parallel`` trials per search; each finished run is one committed row of
``DIR/study.sqlite`` (:class:`~hpea_analysis.study.store.StudyStore`, WAL). Batch ``b`` of a
search is asked from the search's trials before ``b`` by a sampler seeded with
``SeedSequence([seed, crc32(controller), crc32(requirement), b])``, so a rerun asks the same
trials and computes only those not stored (after Ctrl-C too). A changed spec (other than its
budget or description) into the same folder is refused (exit 2).

Each falsifying run (robustness < 0) is written as a scenario TOML, a parameter TOML (the drawn
plant and the controller's table) and a noise TOML that ``hpea simulate`` replays:
``hpea simulate --controller C --scenario S --params P --noise N --requirements R``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hpea_analysis.files import json_clean, write_json, write_text
from hpea_analysis.params import Params
from hpea_analysis.study.spec import NoiseSpec, StudyError

__all__ = ["FalsifyError", "FalsifySpec", "Dimension", "load_falsify", "falsify_from_mapping",
           "run_falsification", "FalsifyOutcome", "summarize", "falsification_table", "cli_falsify",
           "replay_counterexample", "write_counterexample", "ask_batch",
           "SUMMARY_NAME", "COUNTEREXAMPLES", "SAMPLERS", "trial_values"]

SUMMARY_NAME = "falsification.json"
COUNTEREXAMPLES = "counterexamples"
SAMPLERS = ("tpe", "cmaes", "random")
#: Resubmissions of a task lost with a dead worker before its trials are given up.
MAX_RESUBMITS = 3
#: A robustness told to the sampler is capped here (a vacuous requirement's +inf cannot be told).
_TELL_CAP = 1e8


class FalsifyError(StudyError):
    """An invalid falsification spec (one line naming the file and the field)."""


@dataclass(frozen=True)
class Dimension:
    """One searched coordinate: ``group.name`` in [lower, upper] (``integer``: an int range)."""

    group: str
    name: str
    lower: float
    upper: float
    integer: bool = False

    @property
    def key(self) -> str:
        return f"{self.group}.{self.name}"

    def to_dict(self) -> dict:
        return {"group": self.group, "name": self.name, "lower": self.lower, "upper": self.upper,
                "integer": self.integer}


@dataclass(frozen=True)
class FalsifySpec:
    """A validated falsification spec (:func:`load_falsify`)."""

    name: str
    description: str
    seed: int
    controllers: tuple
    requirements: Any  # RequirementSet
    requirements_path: str
    budget: int
    parallel: int
    sampler: str
    startup: int
    family: Any  # TrajectoryFamily
    dimensions: tuple
    fixed_noise: Mapping[str, float]
    nominal: Params
    settings: Mapping[str, Any]
    params_path: str = ""
    source: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def searches(self) -> list[tuple[str, str]]:
        return [(c, r) for c in self.controllers for r in self.requirements.names]

    def definition(self) -> dict:
        """What the trials depend on (the budget and the description do not)."""
        return json_clean({"seed": self.seed, "controllers": list(self.controllers),
                           "requirements": self.requirements.to_dict()["requirement"],
                           "parallel": self.parallel, "sampler": self.sampler, "startup": self.startup,
                           "family": self.family.describe(), "dimensions": [d.to_dict() for d in self.dimensions],
                           "fixed_noise": dict(self.fixed_noise), "nominal": self.nominal.to_dict(),
                           "settings": {c: self.settings[c].to_dict() for c in self.controllers}})

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "budget": self.budget,
                "requirements_file": self.requirements_path, "params_file": self.params_path,
                **self.definition()}


_TOP = {"name", "description", "seed", "controllers", "requirements", "params", "budget",
        "parallel", "sampler", "startup", "family", "plant", "noise"}


def _resolve(p: str, folder: Path) -> Path:
    q = Path(p)
    return q if q.is_absolute() else folder / q


def _interval(v, where, err, integer=False):
    """``[lower, upper]`` or a single number (fixed) -> (lower, upper)."""
    def ok(x):
        if integer:
            return isinstance(x, int) and not isinstance(x, bool)
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
    if ok(v):
        return (v, v)
    if isinstance(v, list) and len(v) == 2 and all(ok(x) for x in v) and v[0] <= v[1]:
        return (v[0], v[1])
    kind = "integers" if integer else "finite numbers"
    raise err(f"{where} = {v!r}: expected [lower, upper] ({kind}, lower <= upper) or one value")


def falsify_from_mapping(data: Mapping[str, Any], origin: str = "falsify",
                         folder: Path = Path(".")) -> FalsifySpec:
    """A validated :class:`FalsifySpec` from a TOML document (errors name ``origin``)."""
    from hpea_analysis.analysis.requirements import load_requirements
    from hpea_analysis.control.registry import registered_names
    from hpea_analysis.control.config import load_config
    from hpea_analysis.params import HPEAInputError
    from hpea_analysis.sim.family import FAMILY_PARAMETERS, FamilyError, TrajectoryFamily

    def err(msg):
        return FalsifyError(f"{origin}: {msg}")

    for k in data:
        if k not in _TOP:
            raise err(f"unknown key {k!r} (keys: {', '.join(sorted(_TOP))})")
    for k in ("name", "seed", "controllers", "requirements", "budget"):
        if k not in data:
            raise err(f"missing key {k!r}")
    name, desc = data["name"], data.get("description", "")
    if not isinstance(name, str) or not name or not isinstance(desc, str):
        raise err("name and description must be strings (name non-empty)")

    def posint(k, default, lo, hi):
        v = data.get(k, default)
        if not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi):
            raise err(f"{k} = {v!r}: expected an integer in [{lo}, {hi}]")
        return v

    seed = posint("seed", None, 0, 2**63 - 1)
    budget = posint("budget", None, 1, 100_000)
    parallel = posint("parallel", 2, 1, 1000)
    startup = posint("startup", 4, 0, 100_000)
    sampler = data.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise err(f"sampler = {sampler!r}: expected one of {list(SAMPLERS)}")
    ctrls = data["controllers"]
    known = registered_names()
    if not (isinstance(ctrls, list) and ctrls and len(set(ctrls)) == len(ctrls)):
        raise err(f"controllers = {ctrls!r}: expected a list of distinct names")
    for c in ctrls:
        if c not in known:
            raise err(f"controllers: unknown controller {c!r} (known: {', '.join(known)})")
    if not isinstance(data["requirements"], str):
        raise err(f"requirements = {data['requirements']!r}: expected a file name")
    req_path = _resolve(data["requirements"], folder)
    try:
        reqs = load_requirements(req_path)
    except HPEAInputError as exc:
        raise err(f"requirements: {exc}") from None
    params_path = ""
    if "params" in data:
        if not isinstance(data["params"], str):
            raise err(f"params = {data['params']!r}: expected a file name")
        params_path = str(_resolve(data["params"], folder))
    try:
        config = load_config(params_path or None)
    except HPEAInputError as exc:
        raise err(f"params: {exc}") from None
    nominal = config.params
    # the reference family (the wide one), intervals narrowed
    ftab = data.get("family", {})
    if not isinstance(ftab, Mapping):
        raise err("family: expected a table [family]")
    over = {}
    for k, v in ftab.items():
        if k not in FAMILY_PARAMETERS:
            raise err(f"family.{k}: unknown family parameter (known: {', '.join(FAMILY_PARAMETERS)})")
        over[k] = tuple(float(x) for x in _interval(v, f"family.{k}", err))
    try:
        family = TrajectoryFamily.from_bounds(over, half_stroke_m=0.5 * nominal.L_S)
    except FamilyError as exc:
        raise err(f"family: {exc}") from None
    dims = [Dimension("family", b.name, b.lower, b.upper) for b in family.bounds if b.free]
    # plant uncertainty: uniform intervals of Params fields
    ptab = data.get("plant", {})
    if not isinstance(ptab, Mapping):
        raise err("plant: expected a table [plant]")
    names = set(nominal.to_dict())
    for k, v in ptab.items():
        if k not in names:
            raise err(f"plant.{k}: not a plant parameter (hpea params lists them)")
        lo, hi = _interval(v, f"plant.{k}", err)
        for x in (lo, hi):
            try:
                nominal.replace(**{k: float(x)})
            except HPEAInputError as exc:
                raise err(f"plant.{k}: {exc}") from None
        if hi > lo:
            dims.append(Dimension("plant", k, float(lo), float(hi)))
    # sensor noise: ranges of NoiseSpec fields
    ntab = data.get("noise", {})
    if not isinstance(ntab, Mapping):
        raise err("noise: expected a table [noise]")
    fixed = {}
    for k, v in ntab.items():
        if k not in NoiseSpec.__dataclass_fields__:
            raise err(f"noise.{k}: unknown key (keys: {', '.join(NoiseSpec.__dataclass_fields__)})")
        integer = k == "delay_samples"
        lo, hi = _interval(v, f"noise.{k}", err, integer)
        if lo < 0 or (integer and hi > 100):
            raise err(f"noise.{k} = {v!r}: must be >= 0" + (" and <= 100" if integer else ""))
        if hi > lo:
            dims.append(Dimension("noise", k, float(lo), float(hi), integer))
        else:
            fixed[k] = int(lo) if integer else float(lo)
    if not dims:
        raise err("nothing to search: every family, plant and noise interval is a single value")
    return FalsifySpec(name, desc, seed, tuple(ctrls), reqs, str(req_path), budget, parallel, sampler,
                       startup, family, tuple(dims), fixed, nominal,
                       {c: config.settings.get(c) for c in ctrls}, params_path, origin)


def load_falsify(path: str | Path) -> FalsifySpec:
    """Read and validate a falsification spec (:class:`FalsifyError` on any bad field)."""
    from hpea_analysis.params import read_toml

    path = Path(path)
    return falsify_from_mapping(read_toml(path, FalsifyError, "falsification spec"), str(path), path.parent)


# --------------------------------------------------------------------------- trials

def _seed(spec: FalsifySpec, controller: str, requirement: str, batch: int) -> int:
    ss = np.random.SeedSequence([spec.seed, zlib.crc32(controller.encode()),
                                 zlib.crc32(requirement.encode()), batch])
    return int(ss.generate_state(1)[0])


def _noise_seed(spec: FalsifySpec, controller: str, requirement: str, number: int) -> tuple:
    ss = np.random.SeedSequence([spec.seed, zlib.crc32(controller.encode()),
                                 zlib.crc32(requirement.encode()), 1_000_000 + number])
    return tuple(int(x) for x in ss.generate_state(4))


def trial_values(spec: FalsifySpec, values: Mapping[str, float]):
    """(family theta, drawn plant, noise spec) of the searched ``values`` (``group.name`` keys)."""
    theta = {b.name: b.lower for b in spec.family.bounds}
    plant, noise = {}, dict(spec.fixed_noise)
    for d in spec.dimensions:
        v = values[d.key]
        if d.group == "family":
            theta[d.name] = float(v)
        elif d.group == "plant":
            plant[d.name] = float(v)
        else:
            noise[d.name] = int(v) if d.integer else float(v)
    return theta, spec.nominal.replace(**plant), NoiseSpec(**noise)


def _trial_input(spec: FalsifySpec, controller: str, requirement: str, number: int,
                 values: Mapping[str, float], version: str):
    from hpea_analysis.control.settings import nominal_model_settings
    from hpea_analysis.study.falsify_run import TrialInput

    theta, plant, noise = trial_values(spec, values)
    settings = nominal_model_settings(controller, spec.nominal, plant, spec.settings[controller])
    doc = {"definition": spec.definition(), "controller": controller, "search": requirement,
           "number": number, "values": dict(values), "code": version}
    key = hashlib.sha256(json.dumps(json_clean(doc), sort_keys=True).encode()).hexdigest()
    return TrialInput(key, controller, requirement, number, theta, plant, settings, noise,
                      _noise_seed(spec, controller, requirement, number), spec.requirements,
                      {k: float(v) for k, v in values.items()})


def _sampler(spec: FalsifySpec, seed: int):
    import warnings

    import optuna

    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if spec.sampler == "cmaes":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.CmaEsSampler(seed=seed, n_startup_trials=spec.startup,
                                                warn_independent_sampling=False)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=spec.startup, constant_liar=True)


def _distributions(spec: FalsifySpec) -> dict:
    from optuna.distributions import FloatDistribution, IntDistribution

    return {d.key: (IntDistribution(int(d.lower), int(d.upper)) if d.integer
                    else FloatDistribution(d.lower, d.upper)) for d in spec.dimensions}


def _objective(row: Mapping, requirement: str) -> float | None:
    """The value told for ``requirement`` (None: the run failed and is told FAIL)."""
    r = row.get("robustness", {})
    if requirement in row.get("vacuous", []):
        return _TELL_CAP
    v = r.get(requirement)
    return None if v is None or not math.isfinite(v) else min(float(v), _TELL_CAP)


def ask_batch(spec: FalsifySpec, controller: str, requirement: str, batch: int,
              history: list[tuple[dict, float | None]]) -> list[dict]:
    """The values of the trials of ``batch`` (numbers ``batch * parallel ...``), asked of a
    sampler seeded for that batch, from the search's earlier trials ``history`` (values, told
    value or None for a failed run) in trial order."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    dists = _distributions(spec)
    study = optuna.create_study(direction="minimize",
                                sampler=_sampler(spec, _seed(spec, controller, requirement, batch)))
    for values, told in history:
        state = optuna.trial.TrialState.COMPLETE if told is not None else optuna.trial.TrialState.FAIL
        study.add_trial(optuna.trial.create_trial(params=values, distributions=dists, value=told,
                                                  state=state))
    n = min(spec.parallel, spec.budget - batch * spec.parallel)
    return [dict(study.ask(dists).params) for _ in range(max(0, n))]


# --------------------------------------------------------------------------- the engine

@dataclass(frozen=True)
class FalsifyOutcome:
    """What one :func:`run_falsification` call did (counts of runs)."""

    searches: int
    budget: int
    already_stored: int
    computed: int
    lost_retried: int
    task_errors: int
    falsified: int
    workers: int
    wall_s: float


def _log_default(m: str) -> None:
    print(m, file=sys.stderr, flush=True)


def _check_definition(store, spec: FalsifySpec, out: Path) -> None:
    meta = store.meta()
    now = spec.definition()
    before = meta.get("definition")
    if before is not None and json.dumps(before, sort_keys=True) != json.dumps(now, sort_keys=True):
        changed = [k for k in now if json.dumps(before.get(k), sort_keys=True) != json.dumps(now[k], sort_keys=True)]
        raise FalsifyError(f"{out}: falsified with other {', '.join(changed) or 'settings'}: its runs "
                           "would be mixed with the new ones; restore the spec or use another --out")
    store.set_meta("definition", now)
    store.set_meta("spec", spec.to_dict())


class _Search:
    """One (controller, requirement) search: its stored trials and its batch in flight."""

    def __init__(self, spec, controller, requirement, stored: dict[int, dict]):
        self.spec, self.controller, self.requirement = spec, controller, requirement
        self.stored = stored  # number -> store row
        self.waiting: set[int] = set()
        self.stopped = False  # a task failed for good: the search asks nothing more

    def next_batch(self):
        """(batch index, {number: values}) of the first batch with trials missing, or None."""
        P = self.spec.parallel
        n_batches = -(-self.spec.budget // P)
        for b in range(n_batches):
            numbers = range(b * P, min((b + 1) * P, self.spec.budget))
            if all(n in self.stored for n in numbers):
                continue
            history = [(self.stored[n]["factors_values"], _objective(self.stored[n]["row"], self.requirement))
                       for n in range(b * P)]
            asked = ask_batch(self.spec, self.controller, self.requirement, b, history)
            return b, {n: v for n, v in zip(numbers, asked) if n not in self.stored}
        return None


def _stored_by_search(store, spec) -> dict[tuple[str, str], dict[int, dict]]:
    keys = {d.key for d in spec.dimensions}
    out: dict = {}
    for r in store.rows():
        f = r["factors"]
        r["factors_values"] = {k: (int(v) if any(d.key == k and d.integer for d in spec.dimensions) else v)
                               for k, v in f.items() if k in keys}
        out.setdefault((r["controller"], f["search"]), {})[int(f["number"])] = r
    return out


def run_falsification(spec: FalsifySpec, out: str | Path, scheduler: str | None = None,
                      workers: int | None = None, progress: bool = True, log=None) -> FalsifyOutcome:
    """Run the trials of ``spec`` missing from ``out``'s store; write the summary and the
    counterexamples (module docstring)."""
    from hpea_analysis.study.falsify_run import trial_code_version
    from hpea_analysis.study.store import StudyStore

    log = log or _log_default
    t0 = time.perf_counter()
    out = Path(out)
    version = trial_code_version()
    counts = dict(computed=0, lost_retried=0, task_errors=0, workers=0)
    with StudyStore(out) as store:
        _check_definition(store, spec, out)
        by_search = _stored_by_search(store, spec)
        current = {s: {n: r for n, r in by_search.get(s, {}).items()
                       if n < spec.budget and r["code_version"] == version} for s in spec.searches}
        already = sum(len(v) for v in current.values())
        total = len(spec.searches) * spec.budget
        log(f"falsify {spec.name}: {len(spec.searches)} searches x budget {spec.budget} = {total} runs, "
            f"{already} already stored, {total - already} to compute")
        if already < total:
            _compute(spec, store, current, version, scheduler, workers, progress, counts, log, total - already)
        rows = [r for s in spec.searches for r in current[s].values()]
    summary = summarize(spec, rows, out, counts, already, version, time.perf_counter() - t0)
    falsified = sum(1 for c in summary["table"].values() for cell in c.values() if cell.get("falsified"))
    return FalsifyOutcome(len(spec.searches), spec.budget, already, counts["computed"],
                          counts["lost_retried"], counts["task_errors"], falsified, counts["workers"],
                          time.perf_counter() - t0)


def _compute(spec, store, current, version, scheduler, workers, progress, counts, log, n_todo) -> None:
    from distributed import as_completed
    from tqdm.auto import tqdm

    from hpea_analysis.study.cluster import ClusterError, dask_client
    from hpea_analysis.study.falsify_run import run_trials

    searches = {s: _Search(spec, s[0], s[1], current[s]) for s in spec.searches}
    bar = tqdm(total=n_todo, desc=f"falsify {spec.name}", file=sys.stderr, disable=not progress,
               unit="run", dynamic_ncols=True, mininterval=0.5)
    with dask_client(scheduler, workers, log) as (client, n_workers):
        counts["workers"] = n_workers
        ac = as_completed()
        pending: dict = {}
        seq = [0]

        def submit(search, ti, attempt=0):
            seq[0] += 1
            f = client.submit(run_trials, [ti], pure=False, key=f"hpea-falsify-{ti.key[:24]}-{attempt}-{seq[0]}")
            pending[f] = (search, ti, attempt)
            ac.add(f)

        def start(search) -> None:
            while not search.waiting and not search.stopped:
                nb = search.next_batch()
                if nb is None:
                    return
                _, asked = nb
                for number, values in asked.items():
                    submit(search, _trial_input(spec, search.controller, search.requirement, number,
                                                values, version))
                    search.waiting.add(number)

        try:
            for s in searches.values():
                start(s)
            for f in ac:
                search, ti, attempt = pending.pop(f)
                if f.status == "error":
                    from distributed.scheduler import KilledWorker

                    exc = f.exception()
                    if isinstance(exc, KilledWorker) and attempt < MAX_RESUBMITS:
                        counts["lost_retried"] += 1
                        log(f"falsify {spec.name}: a run of {search.controller}/{search.requirement} "
                            "lost to a dead worker, resubmitted")
                        submit(search, ti, attempt + 1)
                        continue
                    counts["task_errors"] += 1
                    log(f"falsify {spec.name}: task failed ({type(exc).__name__}: {exc}); the search "
                        f"{search.controller}/{search.requirement} stops here")
                    search.waiting.discard(ti.number)
                    search.stopped = True
                    bar.update(1)
                    continue
                worker_version, results = f.result()
                if worker_version != version:
                    counts["task_errors"] += 1
                    log(f"falsify {spec.name}: a worker runs code version {worker_version}, this client "
                        f"{version}: not stored")
                    search.waiting.discard(ti.number)
                    search.stopped = True
                    continue
                for res in results:
                    if store.put(res, version):
                        counts["computed"] += 1
                    row = {**res, "code_version": version,
                           "factors_values": {k: (int(v) if any(d.key == k and d.integer for d in spec.dimensions)
                                                  else v) for k, v in ti.values.items()}}
                    row["row"] = json.loads(json.dumps(json_clean(res["row"])))
                    search.stored[ti.number] = row
                search.waiting.discard(ti.number)
                bar.update(1)
                if not search.waiting:
                    start(search)
        except ClusterError as exc:
            raise ClusterError(f"falsify {spec.name}: {exc}: {counts['computed']} runs stored in "
                               f"{store.path}; rerun the same command to resume") from None
        finally:
            bar.close()
            if pending and client.status == "running":
                try:
                    client.cancel(list(pending))
                except Exception:  # the scheduler is gone: nothing to cancel
                    pass


# --------------------------------------------------------------------------- results

def _rob(row: Mapping, name: str) -> float:
    if name in row.get("vacuous", []):
        return math.inf
    v = row.get("robustness", {}).get(name)
    return math.nan if v is None else float(v)


def _settings_table(settings) -> dict:
    """The fields of ``settings`` that differ from its class's defaults (for a parameter file)."""
    base = type(settings)().to_dict()
    return {k: v for k, v in settings.to_dict().items() if v != base.get(k)}


def write_counterexample(spec: FalsifySpec, controller: str, values: Mapping[str, float],
                         number: int, search: str, folder: Path) -> dict[str, str]:
    """Write the scenario, parameter and noise TOML of one trial into ``folder``; returns their
    paths (and the ``hpea simulate`` command that replays it)."""
    import tomli_w

    from hpea_analysis.control.settings import nominal_model_settings
    from hpea_analysis.params import TABLE1
    from hpea_analysis.sim.family import family_scenario
    from hpea_analysis.sim.scenarios import scenario_to_toml
    from hpea_analysis.study.falsify_run import noise_toml

    theta, plant, noise = trial_values(spec, values)
    settings = nominal_model_settings(controller, spec.nominal, plant, spec.settings[controller])
    sc = family_scenario(theta, name=f"falsify_{controller}_{search}_{number}")
    base = TABLE1.to_dict()
    doc = {k: v for k, v in plant.to_dict().items() if v != base.get(k)}
    doc[controller] = _settings_table(settings)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {"scenario": folder / "scenario.toml", "params": folder / "params.toml",
             "noise": folder / "noise.toml"}
    write_text(paths["scenario"], scenario_to_toml(sc))
    write_text(paths["params"], "# the drawn plant (fields off Table 1) and the controller's settings "
               "(nominal model mass and friction)\n" + tomli_w.dumps(doc))
    write_text(paths["noise"], "# sensor noise of the run and its generator's seed\n"
               + tomli_w.dumps(noise_toml(noise, _noise_seed(spec, controller, search, number))))
    return {k: str(p) for k, p in paths.items()}


def summarize(spec: FalsifySpec, rows: list[dict], out: Path, counts: Mapping | None = None,
              already: int = 0, version: str = "", wall_s: float = math.nan) -> dict:
    """Per controller and requirement the smallest robustness over every run of the controller,
    the run that gave it, and its counterexample files when negative; written to
    ``out/falsification.json``."""
    counts = counts or {}
    table: dict = {}
    for c in spec.controllers:
        mine = [r for r in rows if r["controller"] == c]
        table[c] = {}
        for req in spec.requirements.requirements:
            rated = [(r, _rob(r["row"], req.name)) for r in mine]
            rated = [(r, v) for r, v in rated if not math.isnan(v)]
            cell: dict[str, Any] = {"unit": req.unit, "runs": len(rated),
                                    "runs_of_own_search": sum(1 for r in mine if r["factors"]["search"] == req.name)}
            if not rated:
                cell.update(min_robustness=math.nan, falsified=False)
            else:
                best, v = min(rated, key=lambda x: (x[1], x[0]["factors"]["search"], x[0]["case"]))
                cell.update(min_robustness=v, falsified=v < 0, vacuous=v == math.inf, vacuous_runs=sum(1 for _, x in rated if x == math.inf),
                            violated_runs=sum(1 for _, x in rated if x < 0), key=best["key"],
                            search=best["factors"]["search"], number=best["case"],
                            completed=best["row"].get("completed"), rmse_mm=best["row"].get("rmse_mm"))
                if v < 0:
                    folder = out / COUNTEREXAMPLES / f"{c}__{req.name}"
                    paths = write_counterexample(spec, c, best["factors_values"], best["case"],
                                                 best["factors"]["search"], folder)
                    rel = {k: str(Path(p).relative_to(out)) for k, p in paths.items()}
                    cell["counterexample"] = rel
                    cell["replay"] = (f"hpea simulate --controller {c} --scenario {paths['scenario']} "
                                      f"--params {paths['params']} --noise {paths['noise']} "
                                      f"--requirements {os.path.normpath(spec.requirements_path)} "
                                      "--out result.json")
            table[c][req.name] = cell
    errors = sum(1 for r in rows if r["row"].get("error"))
    doc = {"name": spec.name, "description": spec.description, "code_version": version,
           "requirements_file": spec.requirements_path,
           "requirements": [r.to_dict() for r in spec.requirements.requirements],
           "controllers": list(spec.controllers),
           "budget": {"runs_per_search": spec.budget, "searches": len(spec.searches),
                      "runs_planned": len(spec.searches) * spec.budget, "runs_done": len(rows),
                      "runs_computed_now": counts.get("computed", 0), "already_stored": already,
                      "run_errors": errors, "incomplete_runs": sum(1 for r in rows if not r["row"].get("completed")),
                      "wall_s_now": wall_s, "run_wall_s": float(sum(r["timing"].get("wall_s", 0.0) for r in rows)),
                      "sampler": spec.sampler, "startup": spec.startup, "parallel": spec.parallel,
                      "seed": spec.seed, "workers": counts.get("workers", 0)},
           "search_space": [d.to_dict() for d in spec.dimensions], "fixed_noise": dict(spec.fixed_noise),
           "table": table}
    write_json(out / SUMMARY_NAME, doc)
    return doc


def falsification_table(folder: str | Path) -> dict | None:
    """The report's data of one falsification folder (None when it has no summary): rows
    requirement x controller of the smallest robustness found (value, unit, falsified, the
    counterexample's files relative to ``folder``), and the budget spent."""
    path = Path(folder) / SUMMARY_NAME
    if not path.is_file():
        return None
    doc = json.loads(path.read_text())
    ctrls = doc["controllers"]
    rows = []
    for req in doc["requirements"]:
        cells = {}
        for c in ctrls:
            cell = doc["table"][c][req["name"]]
            v = cell.get("min_robustness")
            cells[c] = {"min_robustness": math.inf if cell.get("vacuous") else (math.nan if v is None else v),
                        "falsified": bool(cell.get("falsified")), "runs": cell.get("runs", 0),
                        "counterexample": cell.get("counterexample"), "replay": cell.get("replay")}
        rows.append({"requirement": req["name"], "kind": req["kind"], "source": req["source"],
                     "unit": req["unit"], "formula": req["formula"], "cells": cells})
    return {"name": doc["name"], "folder": str(folder), "controllers": ctrls, "rows": rows,
            "budget": doc["budget"], "code_version": doc.get("code_version", ""),
            "never_falsified": [r["requirement"] for r in rows
                                if not any(c["falsified"] for c in r["cells"].values())]}


def replay_counterexample(folder: str | Path, controller: str, requirement: str):
    """Replay the counterexample of ``controller`` and ``requirement`` in the falsification
    folder ``folder`` from its three files, as ``hpea simulate`` does (for the report's plots):
    ``(ClosedLoopResult, {requirement: robustness})``."""
    from hpea_analysis.analysis.requirements import requirements_from_mapping, robustness
    from hpea_analysis.control.registry import build
    from hpea_analysis.control.config import load_config
    from hpea_analysis.model.plant import Plant
    from hpea_analysis.sim.loop import SimOptions, simulate
    from hpea_analysis.sim.scenarios import load_scenario
    from hpea_analysis.study.falsify_run import load_noise
    from hpea_analysis.study.noise import with_noise

    folder = Path(folder)
    doc = json.loads((folder / SUMMARY_NAME).read_text())
    cx = doc["table"][controller][requirement].get("counterexample")
    if cx is None:
        raise KeyError(f"{folder}: no counterexample of {requirement} for {controller}")
    config = load_config(folder / cx["params"])
    noise, seed = load_noise(folder / cx["noise"])
    ctrl = with_noise(build(controller, config.params, config.settings[controller]), noise, seed,
                      config.params)
    result = simulate(Plant(config.params), ctrl, load_scenario(folder / cx["scenario"]), SimOptions())
    reqs = requirements_from_mapping({"requirement": doc["requirements"]}, str(folder / SUMMARY_NAME))
    return result, robustness(result, reqs)


def cli_falsify(args) -> int:
    """``hpea falsify``: validate the spec (exit 2, nothing run), run the missing trials, write
    the summary and the counterexamples; exit 1 when a task was lost, else 0."""
    from hpea_analysis.study.command import run_cluster_command

    return run_cluster_command(
        args, args.spec, load_falsify, run_falsification,
        lambda spec, o: (f"falsify {spec.name}: {o.searches} searches x budget {o.budget}; "
                         f"{o.already_stored} runs already stored, {o.computed} computed, "
                         f"{o.lost_retried} lost and retried, {o.task_errors} task errors; "
                         f"{o.falsified} (controller, requirement) falsified, {o.wall_s:.1f} s "
                         f"-> {Path(args.out) / SUMMARY_NAME}"),
        lambda o: o.task_errors)
