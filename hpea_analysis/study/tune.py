"""Equal-budget tuning of the controllers with optuna on Dask (``hpea tune``).

For every controller and every repeat, one optuna study (TPE or CMA-ES, seeded) in the tuning folder's
SQLite database (``tune.sqlite``, :class:`optuna.storages.RDBStorage`), all with the **same
budget** of trials; a trial is one closed-loop evaluation of the objective: the mean position
RMSE [mm] over the training scenarios (one :func:`hpea_analysis.study.run.run_one` row per
scenario, the rows of one trial in one Dask task).

Ask and tell, in batches: each study asks ``parallel`` trials, their tasks go to the cluster
(every study's batch at once, so the workers stay busy), and when a batch is complete its trials
are told in trial order before the next batch is asked. The sampler of each batch (the tuning
file's ``sampler``, :func:`make_sampler`) is seeded from
``SeedSequence([seed, repeat, crc32(controller), first trial number])``: the trials do not
depend on the number of workers or the order of completion, and a run interrupted between
batches resumes exactly as if uninterrupted. Trials asked but not told when a run was interrupted
(RUNNING in the database) are evaluated with their stored parameters on resume; a larger budget
runs only the remaining trials.

Trial 0 of every study is the controller's Table 1 (or params-file) tuning of its tunable
settings, enqueued (``optuna.Study.enqueue_trial``, user attribute ``start = "table1"``) when
the study is created and every value lies inside its search range (else one line says which
value is outside and nothing is enqueued, never clipped). The best feasible trial is then never
worse than Table 1 on the training set when Table 1 is feasible. A resumed study is never
enqueued again (the storage holds the enqueued trial); a study stored before the enqueue existed
is not given one afterwards (counted: ``table1_trial`` None with the reason).

Samplers. ``"tpe"``: :class:`optuna.samplers.TPESampler` (``constant_liar``; reads the
constraints), the default and the behaviour before the sampler choice existed (the same seeds
give the same trials). ``"cmaes"``: :class:`optuna.samplers.CmaEsSampler` (package ``cmaes``),
seeded the same way. The integer ``N_p`` is sampled by CMA-ES with margin (optuna's
``with_margin``, documented for ``IntDistribution``) when the space has an integer dimension;
the first trials, before one is complete, come from its independent sampler (optuna's
``RandomSampler``, same seed), as do those of a space CMA-ES cannot take (categorical: none is
declared): every trial's origin is counted (``sampled_by``). CmaEsSampler does not read optuna
constraints: an infeasible trial is still recorded and never chosen best, but CMA-ES ranks it
by its RMSE.

Infeasible, not penalised: a trial is *infeasible* when a run of it had a solver failure or a
fallback, a bound violation (input, rate, applied command, non-finite), or a controller sample
slower than its period T_s (``timing = "max"``: the slowest sample after the first, which is
setup; ``"p99"``: the 99th percentile, for a loaded machine where the maximum measures the
operating system's preemption rather than the controller; ``"count"``: counted and reported, not
a constraint, for a machine too loaded to judge real time, where V18 and ``make bench`` on a
quiet machine are the real-time check); its RMSE is
told with optuna constraints > 0 (``Trial.set_constraint``, read by TPE) and it can never be the best.
A trial whose run did not complete (an exception, an abort) is told FAILED. Every kind is
counted in ``tuning.json``. The timing criterion depends on the machine's load: it is the one
part of a tuning run that is not reproducible, and is counted apart (``timing``).

Afterwards the Table 1 settings and each repeat's best feasible trial are evaluated on the
training and the held-out scenarios (rows cached in ``evaluations/study.sqlite``, a
:class:`~hpea_analysis.study.store.StudyStore`; outside the budget, the same for every
controller), and :func:`summarize_tuning` writes ``tuning.json``: tuned settings, RMSE before and
after, the ranking with 95 % t-intervals over the repeats and whether MPC3 wins. With a
``[monte_carlo]`` table the same variants are run through that study's plan
(:mod:`hpea_analysis.study.tune_mc`), summarized under ``monte_carlo``.
"""

from __future__ import annotations

import json
import math
import sys
import time
import warnings
import zlib
from contextlib import ExitStack
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hpea_analysis.files import json_clean, write_json
from hpea_analysis.params import ParameterError
from hpea_analysis.study.plan import RunInput, code_version, run_key
from hpea_analysis.study.spec import NoiseSpec
from hpea_analysis.study.tune_spec import TuneError, TuneSpec, apply_values, load_tune, table1_start

__all__ = ["TuneOutcome", "run_tuning", "judge", "summarize_tuning", "study_name", "sampler_seed",
           "trial_inputs", "cli_tune", "TUNE_DB", "TUNING_JSON", "EVAL_FOLDER",
           "best_trial", "t_interval", "storage_for", "make_sampler", "table1_trial", "sampled_by",
           "START_ATTR", "START_TABLE1", "definition", "DEFINING_FIELDS"]

TUNE_DB = "tune.sqlite"
TUNING_JSON = "tuning.json"
EVAL_FOLDER = "evaluations"
#: Constraint names of a trial (each a count; feasible when all are 0).
CONSTRAINTS = ("solver", "bounds", "timing")
#: The timing figure of a run each timing rule compares with T_s [ms].
TIMING_FIELD = {"max": "calc_max_warm_ms", "p99": "calc_p99_ms", "count": "calc_max_warm_ms"}
#: User attribute of the enqueued start trial, and its value for Table 1's tuning.
START_ATTR = "start"
START_TABLE1 = "table1"
#: The warning CmaEsSampler gives at every tell of a trial with constraints (stated in the
#: module docstring and tuning.json instead of repeated per trial).
_CMA_CONSTRAINT_WARNING = "Constraints have been set, but CmaEsSampler will not use them"


def study_name(controller: str, repeat: int) -> str:
    """The optuna study of ``controller`` in repeat ``repeat`` (from 0)."""
    return f"{controller}-r{repeat}"


#: The fields of a tuning file (``TuneSpec.to_dict()``) that define one study's objective, its
#: search space or its sequence of trials; ``budget``, the held-out set and the Monte Carlo
#: table only extend or evaluate it, so a change of those resumes.
DEFINING_FIELDS = ("seed", "parallel", "sampler", "timing", "nominal", "training",
                   "training_time_scale")


def definition(spec_dict: dict, controller: str) -> dict:
    """What defines the study of ``controller`` in a tuning file's ``to_dict()`` form: the
    :data:`DEFINING_FIELDS`, its fixed settings and its search space."""
    d = {k: spec_dict.get(k) for k in DEFINING_FIELDS}
    d["settings"] = (spec_dict.get("settings") or {}).get(controller)
    d["space"] = (spec_dict.get("spaces") or {}).get(controller)
    return d


def _canonical(o) -> str:
    return json.dumps(json_clean(o), sort_keys=True, separators=(",", ":"), default=str)


def sampler_seed(spec: TuneSpec, controller: str, repeat: int, first_trial: int) -> int:
    """Seed of the sampler that asks the batch starting at trial ``first_trial``."""
    ss = np.random.SeedSequence([spec.seed, repeat, zlib.crc32(controller.encode()), first_trial])
    return int(ss.generate_state(1)[0])


def trial_inputs(spec: TuneSpec, controller: str, settings, params, scenarios) -> list[RunInput]:
    """One :class:`RunInput` per scenario: the controller built on and run on ``params``, no
    noise. ``case`` is a number taken from the run's key (a store's (case, controller) pairs are
    unique)."""
    version = code_version()
    out = []
    for sc in scenarios:
        ri = RunInput(0, controller, settings, params, params, sc, NoiseSpec(), (0,), {})
        key = run_key(ri, version)
        out.append(RunInput(int(key[:15], 16), controller, settings, params, params, sc,
                            NoiseSpec(), (0,), {}, key))
    return out


def judge(results: list[dict], Ts: float, timing_rule: str = "max") -> dict[str, Any]:
    """The objective and constraints of one trial from its :func:`run_one` results.

    ``timing_rule`` ``"max"``: a run is too slow when its slowest warm sample exceeds ``Ts``;
    ``"p99"``: when its 99th percentile does; ``"count"``: the slowest warm samples over ``Ts``
    are counted and reported but do not make the trial infeasible
    (:data:`~hpea_analysis.study.tune_spec.TIMING_RULES`).

    Returns ``{"rmse_mm": [...], "objective": mean RMSE [mm] or NaN, "completed": bool,
    "constraints": {solver, bounds, timing}, "feasible": bool, "error": str}``."""
    rows = [r["row"] for r in results]
    timing = [r.get("timing", {}) for r in results]
    completed = all(r.get("completed") and not r.get("error") for r in rows)
    rmse = [float(r.get("rmse_mm", math.nan)) for r in rows]
    completed = completed and all(math.isfinite(v) for v in rmse)
    c = {"solver": sum(int(r.get("solver_failures", 0)) + int(r.get("fallbacks", 0)) for r in rows),
         "bounds": sum(int(r.get(k, 0)) for r in rows for k in
                       ("bound_violations", "rate_violations", "applied_out_of_bounds",
                        "nonfinite_commands")),
         "timing": sum(int(t.get(TIMING_FIELD[timing_rule], 0.0) > Ts * 1e3) for t in timing)}
    constrained = constrained_keys(timing_rule)
    err = "; ".join(sorted({(r.get("error") or r.get("abort_reason") or "")[:200] for r in rows
                            if r.get("error") or not r.get("completed")}))
    return {"rmse_mm": rmse, "objective": float(np.mean(rmse)) if completed else math.nan,
            "completed": bool(completed), "constraints": c,
            "feasible": bool(completed and not any(c[k] for k in constrained)), "error": err}


def constrained_keys(timing_rule: str) -> tuple:
    """The counts of :data:`CONSTRAINTS` that make a trial infeasible under ``timing_rule``."""
    return CONSTRAINTS if timing_rule != "count" else tuple(k for k in CONSTRAINTS if k != "timing")


@dataclass(frozen=True)
class TuneOutcome:
    """What one ``run_tuning`` call did (counts of trials and runs)."""

    studies: int
    budget: int
    already_told: int
    resumed_running: int
    computed_trials: int
    closed_loop_runs: int
    lost_retried: int
    task_errors: int
    evaluation_runs: int
    workers: int
    wall_s: float
    monte_carlo_runs: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def make_sampler(kind: str, seed: int, space=()):
    """The optuna sampler ``kind`` (:data:`~hpea_analysis.study.tune_spec.SAMPLERS`) seeded with
    ``seed``: ``"tpe"`` TPESampler with constant liar; ``"cmaes"`` CmaEsSampler, with margin
    when ``space`` has an integer dimension (its independent sampler: RandomSampler, same seed)."""
    import optuna

    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed, constant_liar=True)
    if kind == "cmaes":
        with_margin = any(d.scale == "int" for d in space)
        with warnings.catch_warnings():  # with_margin is marked experimental by optuna
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.CmaEsSampler(seed=seed, with_margin=with_margin,
                                                warn_independent_sampling=False)
    raise TuneError(f"sampler = {kind!r}: expected one of ['tpe', 'cmaes']")


def _distributions(space) -> dict:
    from optuna.distributions import FloatDistribution, IntDistribution

    return {d.name: (IntDistribution(int(d.lower), int(d.upper)) if d.scale == "int"
                     else FloatDistribution(d.lower, d.upper, log=d.scale == "log"))
            for d in space}


def storage_for(out: Path):
    """optuna's RDB storage in ``out/tune.sqlite``."""
    import optuna

    return optuna.storages.RDBStorage(f"sqlite:///{(Path(out) / TUNE_DB).resolve()}",
                                      engine_kwargs={"connect_args": {"timeout": 60}})


class _Job:
    """One optuna study (controller, repeat) and its batch in flight."""

    def __init__(self, spec, storage, controller, repeat):
        import optuna

        self.spec, self.controller, self.repeat = spec, controller, repeat
        self.name = study_name(controller, repeat)
        self.study = optuna.create_study(study_name=self.name, storage=storage,
                                         direction="minimize", load_if_exists=True)
        self.dists = _distributions(spec.spaces[controller])
        stored = self.study.user_attrs.get("sampler")
        if stored is None and self.study.get_trials(deepcopy=False):
            stored = "tpe"  # a study stored before the sampler choice existed: TPE
        if stored is not None and stored != spec.sampler:
            raise TuneError(f"sampler = {spec.sampler!r}: study {self.name} in {TUNE_DB} was "
                            f"sampled with {stored!r}; resume it with that sampler or use another --out")
        if stored is None:
            self.study.set_user_attr("sampler", spec.sampler)
        self._check_definition()
        self.start_values, self.start_outside = table1_start(
            spec.settings[controller], spec.nominal, spec.spaces[controller])
        self.batch: dict[int, Any] = {}     # trial number -> optuna Trial
        self.verdicts: dict[int, tuple] = {}  # trial number -> (state, verdict)

    def _check_definition(self) -> None:
        """Refuse to resume a study whose objective or search space changed (:func:`definition`):
        its stored trials would be mixed with the new ones."""
        now = definition(json_clean(self.spec.to_dict()), self.controller)
        attrs = self.study.user_attrs
        if "definition" in attrs:
            before = attrs["definition"]
        elif "spec" in attrs and self.study.get_trials(deepcopy=False):
            before = definition(attrs["spec"], self.controller)  # stored before this check existed
        else:
            before = None
        if before is not None and _canonical(before) != _canonical(now):
            changed = [k for k in now if _canonical(before.get(k)) != _canonical(now[k])]
            raise TuneError(f"study {self.name} in {TUNE_DB} was tuned with other "
                            f"{', '.join(changed) or 'settings'}: its trials would be mixed with "
                            "the new ones; restore the tuning file or use another --out")
        self.study.set_user_attr("definition", now)

    def trials(self):
        return [t for t in self.study.get_trials(deepcopy=False) if t.number < self.spec.budget]

    def running(self):
        import optuna

        return [t for t in self.trials() if t.state == optuna.trial.TrialState.RUNNING]

    def n_told(self) -> int:
        return sum(1 for t in self.trials() if t.state.is_finished())

    def enqueue_table1(self) -> str:
        """Enqueue Table 1's tuning as trial 0 of a new study: ``"enqueued"``; ``"stored"`` when
        the storage holds it already (a resumed study: never twice); otherwise the reason it is
        not enqueued (a value outside its range; a study stored before the enqueue existed)."""
        trials = self.study.get_trials(deepcopy=False)
        if any(t.user_attrs.get(START_ATTR) == START_TABLE1 for t in trials):
            return "stored"
        if self.start_outside:
            return "not enqueued: " + "; ".join(self.start_outside)
        if trials:
            return "not enqueued: the study has trials stored before the Table 1 start existed"
        self.study.enqueue_trial(self.start_values, user_attrs={START_ATTR: START_TABLE1})
        return "enqueued"

    def ask_batch(self) -> list:
        """Trials of the next batch: the interrupted RUNNING ones first, else ``parallel`` new."""
        import optuna

        stale = self.running()
        if stale:
            trials = [optuna.trial.Trial(self.study, t._trial_id) for t in stale]
        else:  # an enqueued (WAITING) trial is the first one asked; it is not started yet
            n_all = sum(1 for t in self.study.get_trials(deepcopy=False)
                        if t.state != optuna.trial.TrialState.WAITING)
            n = min(self.spec.parallel, self.spec.budget - n_all)
            if n <= 0:
                return []
            self.study.sampler = make_sampler(
                self.spec.sampler, sampler_seed(self.spec, self.controller, self.repeat, n_all),
                self.spec.spaces[self.controller])
            trials = [self.study.ask(self.dists) for _ in range(n)]
        self.batch = {t.number: t for t in trials}
        self.verdicts = {}
        return trials

    def tell_batch(self, log) -> int:
        """Tell the complete batch in trial order; returns the trials told."""
        import optuna

        for number in sorted(self.batch):
            trial = self.batch[number]
            state, v = self.verdicts[number]
            trial.set_user_attr("constraints", v.get("constraints", {}))
            trial.set_user_attr("rmse_mm", v.get("rmse_mm", []))
            trial.set_user_attr("feasible", bool(v.get("feasible", False)))
            trial.set_user_attr("error", v.get("error", ""))
            trial.set_user_attr("code_version", code_version())
            with warnings.catch_warnings():  # CmaEsSampler ignores constraints: stated once
                warnings.filterwarnings("ignore", message=_CMA_CONSTRAINT_WARNING)
                if state == "complete":
                    for k in constrained_keys(self.spec.timing_rule):  # TPE reads them (optuna >= 5)
                        trial.set_constraint(k, float(v["constraints"][k]))
                    self.study.tell(trial, v["objective"])
                else:
                    self.study.tell(trial, state=optuna.trial.TrialState.FAIL)
        n = len(self.batch)
        self.batch, self.verdicts = {}, {}
        return n


def _log_default(m):
    print(m, file=sys.stderr, flush=True)


def run_tuning(spec: TuneSpec, out: str | Path, scheduler: str | None = None,
               workers: int | None = None, progress: bool = True, log=None) -> TuneOutcome:
    """Run the trials of ``spec`` missing from ``out/tune.sqlite``, evaluate, write tuning.json.

    Parameters
    ----------
    spec : TuneSpec
    out : path
        The tuning folder (created): ``tune.sqlite``, ``evaluations/study.sqlite``, ``tuning.json``.
    scheduler : str, optional
        Address of an existing Dask scheduler; default an embedded ``LocalCluster``.
    workers : int, optional
        Worker processes of the embedded cluster (default: the number of cores).
    progress : bool
        A progress bar on stderr.
    log : callable, optional
        Where one-line messages go (default: stderr).
    """
    import optuna

    log = log or _log_default
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        return _run_tuning(spec, out, scheduler, workers, progress, log, t0)
    except Exception as exc:  # a damaged or locked store met by SQLAlchemy / sqlite3
        err = _store_failure(exc, out)
        if err is None:
            raise
        raise err from None


def _store_failure(exc, out: Path):
    """A :class:`~hpea_analysis.study.store.StoreError` for a database error of the tuning's
    stores (SQLAlchemy's or sqlite3's), or None for any other exception."""
    import sqlite3

    from hpea_analysis.study.store import store_error

    try:
        from sqlalchemy.exc import DBAPIError, SQLAlchemyError
    except ImportError:  # pragma: no cover - optuna's RDB storage needs it
        DBAPIError = SQLAlchemyError = ()
    if isinstance(exc, sqlite3.DatabaseError):
        return store_error(out, exc, "tuning store")
    if SQLAlchemyError and isinstance(exc, SQLAlchemyError):
        orig = getattr(exc, "orig", None) if isinstance(exc, DBAPIError) else None
        return store_error(out / TUNE_DB, orig or exc, "tuning store")
    return None


def _run_tuning(spec, out, scheduler, workers, progress, log, t0) -> TuneOutcome:
    import optuna

    from hpea_analysis.study.cluster import dask_client
    from hpea_analysis.study.store import check_sqlite_file

    check_sqlite_file(out / TUNE_DB, "studies", "tuning store")  # never touched when damaged
    storage = storage_for(out)
    jobs = [_Job(spec, storage, c, r) for r in range(spec.repeats) for c in spec.controllers]
    starts: dict[str, str] = {}
    for j in jobs:
        j.study.set_user_attr("spec", json_clean(spec.to_dict()))
        starts[j.name] = j.enqueue_table1()
        if starts[j.name] not in ("enqueued", "stored"):
            log(f"tune {spec.name}: {j.name}: Table 1 start {starts[j.name]}")
    told = sum(j.n_told() for j in jobs)
    stale = sum(len(j.running()) for j in jobs)
    total = len(jobs) * spec.budget
    log(f"tune {spec.name}: {len(jobs)} studies x budget {spec.budget} = {total} trials, "
        f"{told} already told, {stale} interrupted trials to re-evaluate")
    counts = dict(trials=0, runs=0, lost_retried=0, task_errors=0, eval_runs=0, mc_runs=0)
    cluster: dict = {"workers": 0}
    with ExitStack() as stack:

        def client():  # one cluster for the trials and the evaluations, started only if needed
            if "client" not in cluster:
                cluster["client"], cluster["workers"] = stack.enter_context(
                    dask_client(scheduler, workers, log))
            return cluster["client"]

        if told < total:
            _drive(jobs, client(), spec, counts, progress, total - told, log)
        evaluations = _evaluate(spec, jobs, out, client, counts, log)
        mc = None
        if spec.monte_carlo is not None:
            from hpea_analysis.study.tune_mc import run_monte_carlo

            mc = run_monte_carlo(spec, _variants(spec, jobs), out, client, counts, log)
    n_workers = cluster["workers"]
    summary = summarize_tuning(spec, jobs, evaluations)
    if mc is not None:
        summary["monte_carlo"] = mc
    summary["outcome"] = {"trials_computed": counts["trials"], "lost_retried": counts["lost_retried"],
                          "task_errors": counts["task_errors"]}
    write_json(out / TUNING_JSON, summary)
    return TuneOutcome(studies=len(jobs), budget=spec.budget, already_told=told,
                       resumed_running=stale, computed_trials=counts["trials"],
                       closed_loop_runs=counts["runs"], lost_retried=counts["lost_retried"],
                       task_errors=counts["task_errors"], evaluation_runs=counts["eval_runs"],
                       workers=n_workers, wall_s=time.perf_counter() - t0,
                       monte_carlo_runs=counts["mc_runs"])


def _drive(jobs, client, spec, counts, progress, n_todo, log) -> None:
    """The ask/tell loop over every study's batches on the cluster."""
    from tqdm.auto import tqdm

    from hpea_analysis.study.engine import FAILED, RESUBMITTED, ClusterRuns

    runs = ClusterRuns(client, code_version(), "hpea-tune", log)
    bar = tqdm(total=n_todo, desc=f"tune {spec.name}", file=sys.stderr, disable=not progress,
               unit="trial", dynamic_ncols=True, mininterval=0.5)

    def start(job) -> None:
        for trial in job.ask_batch():
            base = spec.settings[job.controller]
            try:
                settings, params = apply_values(base, spec.nominal, spec.spaces[job.controller],
                                                trial.params)
                settings.check_against(params)
            except ParameterError as exc:  # counted: a failed trial, never a silent penalty
                job.verdicts[trial.number] = ("fail", {"error": f"invalid settings: {exc}"})
                continue
            ris = trial_inputs(spec, job.controller, settings, params, spec.training)
            runs.submit(ris, (job, trial.number, settings.Ts))
        finish_if_done(job)

    def finish_if_done(job) -> None:
        if job.batch and len(job.verdicts) == len(job.batch):
            n = job.tell_batch(log)
            counts["trials"] += n
            bar.update(n)
            start(job)

    from hpea_analysis.study.cluster import ClusterError

    try:
        for job in jobs:
            start(job)
        try:
            for _, (job, number, Ts), status, out in runs.finished():
                if status == RESUBMITTED:
                    counts["lost_retried"] += 1
                    log(f"tune {spec.name}: trial {job.name}#{number} lost to a dead worker, resubmitted")
                    continue
                if status == FAILED:  # counted, the trial fails: nothing stored
                    counts["task_errors"] += 1
                    job.verdicts[number] = ("fail", {"error": out})
                else:
                    counts["runs"] += len(out)
                    v = judge(out, Ts, spec.timing_rule)
                    job.verdicts[number] = ("complete" if v["completed"] else "fail", v)
                finish_if_done(job)
        except ClusterError as exc:
            raise ClusterError(f"tune {spec.name}: {exc}: {counts['trials']} trials finished and "
                               f"told to {TUNE_DB}; rerun the same command to resume") from None
    finally:
        bar.close()
        runs.cancel()


def best_trial(job):
    """The best feasible COMPLETE trial of ``job`` (lowest objective, then lowest number), or None."""
    import optuna

    ok = [t for t in job.trials() if t.state == optuna.trial.TrialState.COMPLETE
          and t.user_attrs.get("feasible")]
    return min(ok, key=lambda t: (t.value, t.number)) if ok else None


def table1_trial(job):
    """The stored Table 1 start trial of ``job`` (a FrozenTrial), or None."""
    return next((t for t in job.trials() if t.user_attrs.get(START_ATTR) == START_TABLE1), None)


def sampled_by(job) -> dict[str, int]:
    """Where each stored trial's values came from: ``table1`` (the enqueued start) and, for TPE,
    ``tpe``; for CMA-ES, ``cmaes`` (a trial CMA-ES sampled: its ``...:generation`` system
    attribute) and ``independent`` (its independent RandomSampler: before a trial was complete,
    or a parameter CMA-ES cannot take)."""
    import optuna

    ts = [t for t in job.trials() if t.state != optuna.trial.TrialState.WAITING]
    start = sum(1 for t in ts if t.user_attrs.get(START_ATTR) == START_TABLE1)
    rest = [t for t in ts if t.user_attrs.get(START_ATTR) != START_TABLE1]
    if job.spec.sampler != "cmaes":
        return {"table1": start, job.spec.sampler: len(rest)}
    cma = sum(1 for t in rest if any(k.endswith(":generation") for k in t.system_attrs))
    return {"table1": start, "cmaes": cma, "independent": len(rest) - cma}


def _start_record(job, bt) -> dict[str, Any]:
    """The Table 1 start of one study and how the best trial compares with it (training set)."""
    import optuna

    t1 = table1_trial(job)
    done = t1 is not None and t1.state == optuna.trial.TrialState.COMPLETE
    feasible = bool(done and t1.user_attrs.get("feasible"))
    if t1 is not None:
        status = "enqueued as trial 0"
    elif job.start_outside:
        status = "not enqueued: " + "; ".join(job.start_outside)
    else:
        status = "not enqueued: the study has trials stored before the Table 1 start existed"
    return {"table1_trial": None if t1 is None else t1.number,
            "table1_start": status,
            "table1_objective_mm": t1.value if done else None,
            "table1_feasible": None if t1 is None or not done else feasible,
            "never_worse_than_table1": (bool(bt.value <= t1.value)
                                        if feasible and bt is not None else None),
            "sampled_by": sampled_by(job)}


def _trial_counts(job) -> dict[str, int]:
    import optuna

    ts = job.trials()
    done = [t for t in ts if t.state == optuna.trial.TrialState.COMPLETE]
    out = {"trials": len(ts), "complete": len(done),
           "feasible": sum(1 for t in done if t.user_attrs.get("feasible")),
           "failed": sum(1 for t in ts if t.state == optuna.trial.TrialState.FAIL),
           "running": sum(1 for t in ts if t.state == optuna.trial.TrialState.RUNNING)}
    for k in CONSTRAINTS:
        out[f"infeasible_{k}"] = sum(1 for t in done if t.user_attrs.get("constraints", {}).get(k, 0) > 0)
    return out


def _variants(spec, jobs):
    """(controller, variant, settings, params): "table1" and "r<k>" per repeat with a best trial."""
    out = []
    for c in spec.controllers:
        out.append((c, "table1", spec.settings[c], spec.nominal))
    for j in jobs:
        bt = best_trial(j)
        if bt is not None:
            s, p = apply_values(spec.settings[j.controller], spec.nominal,
                                spec.spaces[j.controller], bt.params)
            out.append((j.controller, f"r{j.repeat}", s, p))
    return out


def _evaluate(spec, jobs, out, client, counts, log) -> dict:
    """Rows of every variant on the training and held-out scenarios (cached in a StudyStore);
    ``client()`` gives the Dask client."""
    from hpea_analysis.study.cluster import ClusterError
    from hpea_analysis.study.engine import FAILED, RESUBMITTED, ClusterRuns
    from hpea_analysis.study.store import StudyStore

    plan = []
    for c, variant, s, p in _variants(spec, jobs):
        for which, scs in (("training", spec.training), ("heldout", spec.heldout)):
            for ri in trial_inputs(spec, c, s, p, scs):
                plan.append((c, variant, which, s.Ts, ri))
    version = code_version()
    with StudyStore(Path(out) / EVAL_FOLDER) as store:
        stored = store.keys()
        missing = [x[4] for x in plan if x[4].key not in stored]
        if missing:
            log(f"tune {spec.name}: {len(missing)} evaluation runs (Table 1 and tuned settings)")
            runs = ClusterRuns(client(), version, "hpea-eval", log)
            try:
                for ri in missing:
                    runs.submit([ri])
                for batch, _, status, res in runs.finished():
                    if status == RESUBMITTED:  # lost with a dead worker: resubmitted, counted
                        counts["lost_retried"] += 1
                        log(f"tune {spec.name}: evaluation run lost to a dead worker, resubmitted")
                    elif status == FAILED:  # counted; the variant's figures say "missing"
                        counts["task_errors"] += 1
                        log(f"tune {spec.name}: evaluation {res}; not stored")
                    else:
                        store.put(res[0], version)
                        counts["eval_runs"] += 1
            except ClusterError as exc:
                raise ClusterError(f"tune {spec.name}: {exc}: {counts['eval_runs']} evaluation "
                                   f"runs finished and stored in {store.path}; rerun the same "
                                   "command to compute the rest") from None
            finally:
                runs.cancel()
        rows = {r["key"]: r for r in store.rows([x[4].key for x in plan])}
    ev: dict = {}
    for c, variant, which, Ts, ri in plan:
        ev.setdefault(c, {}).setdefault(variant, {}).setdefault(which, []).append(
            (ri.scenario.name, rows.get(ri.key), Ts))
    return ev


def t_interval(values) -> dict[str, Any]:
    """Mean and two-sided 95 % Student-t interval of ``values`` (NaN bounds for fewer than 2)."""
    from scipy.stats import t as student_t

    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, "mean": math.nan, "ci95": [math.nan, math.nan], "values": []}
    m = float(a.mean())
    if a.size < 2:
        return {"n": 1, "mean": m, "ci95": [math.nan, math.nan], "values": a.tolist()}
    lo, hi = student_t.interval(0.95, a.size - 1, loc=m, scale=a.std(ddof=1) / math.sqrt(a.size))
    return {"n": int(a.size), "mean": m, "ci95": [float(lo), float(hi)], "values": a.tolist()}


def _figures(entries, timing_rule) -> dict[str, Any]:
    """Per-scenario RMSE, their mean, feasibility of the rows of one (variant, set)."""
    results = [{"row": r["row"], "timing": r.get("timing", {})} if r else
               {"row": {"completed": False, "error": "missing"}} for _, r, _ in entries]
    Ts = entries[0][2]
    v = judge(results, Ts, timing_rule)
    return {"rmse_mm": {n: x for (n, _, _), x in zip(entries, v["rmse_mm"])},
            "mean_rmse_mm": float(np.mean(v["rmse_mm"])) if v["completed"] else math.nan,
            "feasible": v["feasible"], "constraints": v["constraints"], "error": v["error"]}


def summarize_tuning(spec: TuneSpec, jobs, evaluations) -> dict[str, Any]:
    """The data of ``tuning.json`` (see the module docstring)."""
    import optuna

    per: dict[str, Any] = {}
    for c in spec.controllers:
        ev = evaluations.get(c, {})
        table1 = {d.name: _value(spec.settings[c], spec.nominal, d) for d in spec.spaces[c]}
        before = {w: _figures(ev["table1"][w], spec.timing_rule) for w in ("training", "heldout")}
        reps = []
        for j in (j for j in jobs if j.controller == c):
            bt = best_trial(j)
            rec = {"repeat": j.repeat, "study": j.name, "counts": _trial_counts(j),
                   "closed_loop_evaluations": _trial_counts(j)["trials"] * len(spec.training),
                   "best_trial": None if bt is None else bt.number,
                   "best_objective_mm": None if bt is None else bt.value,
                   "values": None if bt is None else {d.name: bt.params[d.name] for d in spec.spaces[c]},
                   "after": None, **_start_record(j, bt)}
            if bt is not None and f"r{j.repeat}" in ev:
                rec["after"] = {w: _figures(ev[f"r{j.repeat}"][w], spec.timing_rule) for w in ("training", "heldout")}
            reps.append(rec)
        after = {w: t_interval([r["after"][w]["mean_rmse_mm"] for r in reps if r["after"]])
                 for w in ("training", "heldout")}
        _, outside = table1_start(spec.settings[c], spec.nominal, spec.spaces[c])
        per[c] = {"space": [d.to_dict() for d in spec.spaces[c]], "table1": table1,
                  "before": before, "repeats": reps, "after": after,
                  "table1_outside_range": outside}
    rank = sorted(spec.controllers, key=lambda c: (_nan_last(per[c]["after"]["heldout"]["mean"]), c))
    rank_before = sorted(spec.controllers,
                         key=lambda c: (_nan_last(per[c]["before"]["heldout"]["mean_rmse_mm"]), c))
    first_per_repeat = []
    for r in range(spec.repeats):
        vals = {c: per[c]["repeats"][r]["after"]["heldout"]["mean_rmse_mm"]
                for c in spec.controllers if per[c]["repeats"][r]["after"]}
        vals = {c: v for c, v in vals.items() if math.isfinite(v)}
        first_per_repeat.append(min(vals, key=lambda c: (vals[c], c)) if len(vals) == len(spec.controllers) else None)
    trials = {c: [r["counts"]["trials"] for r in per[c]["repeats"]] for c in spec.controllers}
    return {"name": spec.name, "code_version": tuning_code_versions(jobs), "description": spec.description, "seed": spec.seed,
            "budget": spec.budget, "repeats": spec.repeats, "parallel": spec.parallel,
            "sampler": _sampler_text(spec, optuna.__version__),
            "sampler_kind": spec.sampler,
            "objective": "mean position RMSE over the training scenarios [mm]",
            "timing_rule": spec.timing_rule,
            "controllers": list(spec.controllers),
            "training": [sc.name for sc in spec.training], "heldout": [sc.name for sc in spec.heldout],
            "training_time_scale": spec.training_time_scale,
            "heldout_time_scale": spec.heldout_time_scale,
            "trials_per_study": trials,
            "equal_budget": len({n for v in trials.values() for n in v}) == 1,
            "per_controller": per,
            "ranking_after_heldout": rank, "ranking_before_heldout": rank_before,
            "first_per_repeat": first_per_repeat,
            "answer": _answer(spec, per, rank, first_per_repeat)}


def tuning_code_versions(jobs) -> dict[str, Any]:
    """The code versions behind a tuning summary: ``evaluations`` (the held-out evaluation and
    the Monte Carlo, always computed by the current code: their runs' keys hold it) and
    ``trials`` (trials per code version that ran them, "unrecorded" for none; a rerun after a
    code change keeps the search's trials and recomputes only the evaluations)."""
    by: dict[str, int] = {}
    for j in jobs:
        for t in j.trials():
            v = str(t.user_attrs.get("code_version", "unrecorded"))
            by[v] = by.get(v, 0) + 1
    return {"evaluations": code_version(), "trials": dict(sorted(by.items()))}


def _sampler_text(spec, version: str) -> str:
    if spec.sampler == "cmaes":
        margin = any(d.scale == "int" for sp in spec.spaces.values() for d in sp)
        return (f"optuna {version} CmaEsSampler ({'with margin for the integer N_p, ' if margin else ''}"
                "independent RandomSampler before a trial is complete; it does not read the "
                "constraints: infeasible trials are recorded, never best), seeded per batch, "
                "Table 1 as trial 0")
    return (f"optuna {version} TPESampler (constant_liar, constraints), seeded per batch, "
            "Table 1 as trial 0")


def _nan_last(v) -> float:
    return v if isinstance(v, float) and math.isfinite(v) else math.inf


def _value(settings, params, d):
    obj = params if d.target == "params" else settings
    v = getattr(obj, d.field)
    return v[d.index] if d.index >= 0 else v


def _answer(spec, per, rank, first_per_repeat) -> dict[str, Any]:
    """Does MPC3 win (lowest held-out mean RMSE after equal tuning), and how surely?"""
    if "mpc3" not in spec.controllers or len(spec.controllers) < 2:
        return {"asked": False, "text": "MPC3 and another controller are not both tuned here."}
    wins = sum(1 for f in first_per_repeat if f == "mpc3")
    first = rank[0]
    m3 = per["mpc3"]["after"]["heldout"]
    others = [c for c in spec.controllers if c != "mpc3"]
    separated = all(math.isfinite(m3["ci95"][1]) and math.isfinite(per[o]["after"]["heldout"]["ci95"][0])
                    and m3["ci95"][1] < per[o]["after"]["heldout"]["ci95"][0] for o in others)
    mpc3_first = first == "mpc3" and math.isfinite(m3["mean"])
    if mpc3_first:
        text = (f"yes: after equal tuning MPC3 has the lowest mean held-out RMSE ({m3['mean']:.2f} mm), "
                f"first in {wins} of {spec.repeats} repeats; "
                + ("its 95 % interval is apart from every other controller's."
                   if separated else "but its 95 % interval overlaps another controller's."))
    else:
        fm = per[first]["after"]["heldout"]["mean"]
        text = (f"no: after equal tuning {first} has the lowest mean held-out RMSE ({fm:.2f} mm) "
                f"against MPC3's {m3['mean']:.2f} mm; MPC3 is first in {wins} of {spec.repeats} repeats.")
    return {"asked": True, "mpc3_first": bool(mpc3_first), "mpc3_first_repeats": wins,
            "separated": bool(separated), "first": first, "text": text}


def cli_tune(args) -> int:
    """``hpea tune``: validate the tuning file (exit 2 on a bad field, nothing run), run the
    missing trials, evaluate, write ``tuning.json``; exit 1 when a task was lost, else 0."""
    from hpea_analysis.study.command import run_cluster_command

    return run_cluster_command(
        args, args.tune, load_tune, run_tuning,
        lambda spec, o: (f"tune {spec.name}: {o.studies} studies x budget {o.budget}; {o.already_told} "
                         f"trials already told, {o.resumed_running} interrupted re-evaluated, "
                         f"{o.computed_trials} computed ({o.closed_loop_runs} closed-loop runs), "
                         f"{o.evaluation_runs} evaluation runs, {o.monte_carlo_runs} Monte Carlo runs, "
                         f"{o.lost_retried} lost and retried, {o.task_errors} task errors, "
                         f"{o.wall_s:.1f} s -> {Path(args.out) / TUNING_JSON}"),
        lambda o: o.task_errors)
