"""hpea_analysis.parallel: the one local process pool keeps the order of its jobs, reports each
finished job once, passes a worker's exception on, and reads its default from HPEA_WORKERS."""

from __future__ import annotations

import os
import time

import pytest

from hpea_analysis.parallel import default_workers, process_map


def _slow_square(x: int, delay: float) -> tuple[int, int]:
    time.sleep(delay)
    return x * x, os.getpid()


def _fails(x: int):
    raise ValueError(f"job {x} failed")


def test_results_keep_the_order_of_the_jobs_whatever_order_they_finish_in():
    # the first job sleeps longest, so it finishes last on two workers
    jobs = [(i, 0.3 if i == 0 else 0.01) for i in range(6)]
    done: list[int] = []
    out = process_map(_slow_square, jobs, workers=2, on_done=done.append)
    assert [r[0] for r in out] == [0, 1, 4, 9, 16, 25]
    assert sorted(done) == list(range(6)) and done[-1] == 0
    assert os.getpid() not in {pid for _, pid in out}  # ran in worker processes


def test_one_worker_runs_here():
    out = process_map(_slow_square, [(3, 0.0), (4, 0.0)], workers=1)
    assert out == [(9, os.getpid()), (16, os.getpid())]


def test_a_worker_exception_reaches_the_caller():
    with pytest.raises(ValueError, match=r"job [12] failed"):  # whichever finishes first
        process_map(_fails, [(1,), (2,)], workers=2)


@pytest.mark.parametrize("env, expected", [("3", 3), ("0", 1), ("x", None), (None, None)])
def test_default_workers_read_hpea_workers(env, expected, monkeypatch):
    if env is None:
        monkeypatch.delenv("HPEA_WORKERS", raising=False)
    else:
        monkeypatch.setenv("HPEA_WORKERS", env)
    # no (valid) setting: min(2, cores), the study engine's default on this 2-core machine
    assert default_workers() == (expected if expected is not None else max(1, min(2, os.cpu_count() or 1)))


def test_sensitivity_runs_on_the_pool_equal_the_runs_made_here(monkeypatch):
    """The report's sensitivity jobs (analysis.closed_loop) give the same Table 2 records on two
    worker processes as in this process: the pool only moves where the runs are made."""
    from hpea_analysis.analysis import closed_loop as CL
    from hpea_analysis.params import TABLE1
    from hpea_analysis.sim.loop import SimOptions
    from hpea_analysis.sim.scenarios import Scenario, Segment

    sc = Scenario((Segment("hold", 0.02, label="rest"), Segment("step", 0.08, to=0.02, label="step")), 0.0,
                  "pool-check", "a short step")
    jobs = [(("vel", v, "linear"), TABLE1, sc, "linear", SimOptions(velocity=v))
            for v in ("state", "backward_difference")]
    monkeypatch.setenv("HPEA_WORKERS", "2")
    pooled = CL._run_jobs(jobs, None, "check")
    monkeypatch.setenv("HPEA_WORKERS", "1")
    here = CL._run_jobs(jobs, None, "check")
    assert list(pooled) == list(here) == sorted((j[0] for j in jobs), key=str)
    for k in here:
        assert {f: pooled[k][0][f] for f in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N")} == \
            {f: here[k][0][f] for f in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N")}
    # the two velocity estimates are different runs (the jobs are not mixed up)
    assert here[jobs[0][0]][0]["rmse_mm"] != here[jobs[1][0]][0]["rmse_mm"]
