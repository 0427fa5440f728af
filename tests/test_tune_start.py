"""``hpea tune``'s Table 1 start (trial 0) and sampler choice, on real optuna without closed loops.

The ask/tell code of :class:`hpea_analysis.study.tune._Job` runs against optuna's SQLite storage
with verdicts told by the test: the stored values of ``studies/tune_small/tune.sqlite`` (the
small tuning as computed at commit 36bfec8, before the Table 1 start and the sampler choice
existed: ``studies/tune_small/PROVENANCE.md``) or a deterministic function of the parameters.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import optuna
import pytest

from hpea_analysis.study.tune import (START_ATTR, START_TABLE1, _Job, _start_record, sampled_by,
                                      storage_for, study_name)
from hpea_analysis.study.tune_spec import TuneError, load_tune, tune_from_mapping

ROOT = Path(__file__).resolve().parents[1]
STORED = ROOT / "studies" / "tune_small"
TIME_SCALE = 0.3 / 11.0


def _stored_storage(tmp_path):
    """A copy of the stored small tuning's optuna database (the repository's file stays untouched)."""
    shutil.copy(STORED / "tune.sqlite", tmp_path / "stored.sqlite")
    return optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'stored.sqlite'}")


def _verdict_from(t):
    """The verdict a stored trial was told with (its value and constraint counts)."""
    if t.state != optuna.trial.TrialState.COMPLETE:
        return ("fail", {"error": t.user_attrs.get("error", "")})
    return ("complete", {"objective": t.value, "constraints": t.user_attrs["constraints"],
                         "rmse_mm": t.user_attrs["rmse_mm"], "feasible": t.user_attrs["feasible"],
                         "error": ""})


def _replay(job, stored, enqueue: bool):
    """Drive ``job`` batch by batch as run_tuning does, telling each trial the stored trial's
    verdict of the same sampled position; returns the asked trials' params in trial order."""
    if enqueue:
        assert job.enqueue_table1() == "enqueued"
    asked = {}
    while True:
        batch = job.ask_batch()
        if not batch:
            break
        for t in batch:
            asked[t.number] = dict(t.params)
            if not enqueue or t.number >= job.spec.parallel:
                src = stored[t.number]
            else:  # trials 1-3 are the stored 0-2; Table 1 is told the displaced trial 3's verdict
                src = stored[t.number - 1] if t.number else stored[job.spec.parallel - 1]
            job.verdicts[t.number] = _verdict_from(src)
        job.tell_batch(lambda m: None)
    return [asked[k] for k in sorted(asked)]


def test_tpe_without_start_reproduces_the_stored_small_tuning(tmp_path):
    """sampler = "tpe" is today's behaviour: replaying the stored verdicts of every one of the
    12 studies of studies/tune_small (seed 20261216, budget 12, parallel 4) asks exactly the
    stored trials, value for value."""
    spec = load_tune(ROOT / "studies" / "tune_small.toml")
    assert spec.sampler == "tpe"
    src = _stored_storage(tmp_path)
    memory = optuna.storages.InMemoryStorage()  # the replay's own storage (fast; same sampling)
    for r in range(spec.repeats):
        for c in spec.controllers:
            stored = optuna.load_study(study_name=study_name(c, r), storage=src).trials
            job = _Job(spec, memory, c, r)
            assert _replay(job, stored, enqueue=False) == [t.params for t in stored], (c, r)


def test_table1_start_shifts_only_the_first_batch_of_the_stored_trials(tmp_path):
    """With the Table 1 start, trial 0 is Table 1's tuning; the sampler's trials 1-3 are the
    stored trials 0-2 (the first batch's sampler has the same seed; the enqueued trial takes no
    draw) and trials 4-11 the stored ones (all inside TPE's 10 random startup trials, seeded per
    batch, so the Table 1 value told does not move them)."""
    spec = load_tune(ROOT / "studies" / "tune_small.toml")
    src = _stored_storage(tmp_path)
    memory = optuna.storages.InMemoryStorage()
    for c in spec.controllers:
        stored = optuna.load_study(study_name=study_name(c, 0), storage=src).trials
        job = _Job(spec, memory, c, 0)
        got = _replay(job, stored, enqueue=True)
        assert got[0] == job.start_values
        assert got[1:4] == [t.params for t in stored[0:3]], c
        assert got[4:] == [t.params for t in stored[4:12]], c
        assert sampled_by(job) == {"table1": 1, "tpe": 11}


def _doc(**changes):
    doc = {"name": "tune_start", "seed": 11, "budget": 16, "repeats": 1, "parallel": 4,
           "timing": "count", "controllers": ["mpc3"],
           "training": {"scenarios": ["paper"], "time_scale": TIME_SCALE},
           "heldout": {"scenarios": ["member:3"], "time_scale": TIME_SCALE}}
    doc.update(changes)
    return doc


def _synthetic(params) -> float:
    """A deterministic objective of the trial's values (a bowl in the log of the weights)."""
    return sum((math.log10(v) - 1.0) ** 2 if isinstance(v, float) and v > 0 else 0.01 * v
               for v in params.values())


def _drive_synthetic(spec) -> tuple[list[dict], _Job]:
    job = _Job(spec, optuna.storages.InMemoryStorage(), "mpc3", 0)
    assert job.enqueue_table1() == "enqueued"
    while True:
        batch = job.ask_batch()
        if not batch:
            break
        for t in batch:
            job.verdicts[t.number] = ("complete", {
                "objective": _synthetic(t.params), "rmse_mm": [_synthetic(t.params)],
                "constraints": {"solver": 0, "bounds": 0, "timing": 0}, "feasible": True,
                "error": ""})
        job.tell_batch(lambda m: None)
    return [dict(t.params) for t in job.trials()], job


def test_cmaes_differs_from_tpe_and_repeats_itself_for_the_same_seed():
    """sampler = "cmaes" (CmaEsSampler with margin: MPC3's space has the integer N_p): its
    trials after the first batch differ from TPE's for the same seed, and a rerun with the same
    seed in a new storage asks the same 16 trials. The first batch is the same in both: Table
    1, then three draws of optuna's RandomSampler with the batch seed (TPE's startup sampler and
    CMA-ES's independent sampler)."""
    tpe, _ = _drive_synthetic(tune_from_mapping(_doc(), origin="t"))
    cma_spec = tune_from_mapping(_doc(sampler="cmaes"), origin="t")
    cma1, job1 = _drive_synthetic(cma_spec)
    cma2, _ = _drive_synthetic(cma_spec)  # a rerun: a new storage, the same seed
    assert len(tpe) == len(cma1) == 16
    assert cma1 == cma2
    assert tpe[:4] == cma1[:4]
    assert all(a != b for a, b in zip(tpe[4:], cma1[4:]))
    assert cma1[0] == job1.start_values  # Table 1's MPC3 tuning
    # trial 0 the start, trials 1-3 independent (no trial complete yet), 4-15 CMA-ES with margin
    assert sampled_by(job1) == {"table1": 1, "cmaes": 12, "independent": 3}
    assert all(any(k.startswith("cmawm:") for k in t.system_attrs) for t in job1.trials()[4:])
    lo, hi = 5, 30  # MPC3Settings.tunable["N_p"]
    assert all(isinstance(p["N_p"], int) and lo <= p["N_p"] <= hi for p in cma1)


def test_resumed_study_is_not_enqueued_twice_and_sampler_cannot_change(tmp_path):
    spec = tune_from_mapping(_doc(controllers=["linear"]), origin="t")
    job = _Job(spec, storage_for(tmp_path), "linear", 0)
    assert job.enqueue_table1() == "enqueued"
    again = _Job(spec, storage_for(tmp_path), "linear", 0)  # a resumed run
    assert again.enqueue_table1() == "stored"
    trials = again.study.get_trials()
    assert len(trials) == 1 and trials[0].user_attrs[START_ATTR] == START_TABLE1
    assert trials[0].state == optuna.trial.TrialState.WAITING
    # asked first, and the batch still has `parallel` trials
    batch = again.ask_batch()
    assert [t.number for t in batch] == [0, 1, 2, 3] and batch[0].params == again.start_values
    with pytest.raises(TuneError, match="sampled with 'tpe'"):
        _Job(tune_from_mapping(_doc(controllers=["linear"], sampler="cmaes"), origin="t"),
             storage_for(tmp_path), "linear", 0)


def test_table1_outside_a_narrowed_range_is_not_enqueued(tmp_path):
    """LinearPDSettings' Table 1 K_Pc is 2000 N/m: a range [300, 1000] excludes it; nothing is
    enqueued (never clipped), the reason names the value and the range."""
    spec = tune_from_mapping(_doc(controllers=["linear"],
                                  space={"linear": {"K_Pc": [300.0, 1000.0]}}), origin="t")
    job = _Job(spec, storage_for(tmp_path), "linear", 0)
    assert job.enqueue_table1() == "not enqueued: K_Pc = 2000 outside [300, 1000] N/m"
    assert job.study.get_trials() == []
    rec = _start_record(job, None)  # what tuning.json says of this study
    assert rec["table1_trial"] is None and rec["never_worse_than_table1"] is None
    assert rec["table1_start"] == "not enqueued: K_Pc = 2000 outside [300, 1000] N/m"
    # a study stored before the start existed gets no start afterwards
    (tmp_path / "old").mkdir()
    old = _Job(tune_from_mapping(_doc(controllers=["linear"]), origin="t"),
               storage_for(tmp_path / "old"), "linear", 0)
    old.ask_batch()
    assert old.enqueue_table1().startswith("not enqueued: the study has trials stored before")
