"""The study engine on real Dask clusters (V26 determinism, V27 fault tolerance, issue 15).

Every cluster is a real ``distributed.LocalCluster`` on loopback (never a mock), closed at the
end. The study is tiny: the linear controller and MPC2 on the paper-like scenario at 1/10 of
its durations (1.2 s), 8 cases of a drawn load mass, with noise and delay.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from distributed import Client

from hpea_analysis.study.engine import run_study
from hpea_analysis.study.plan import plan
from hpea_analysis.study.spec import study_from_mapping
from hpea_analysis.study.store import StudyStore

ROOT = Path(__file__).resolve().parents[1]

STUDY = {
    "name": "engine_test", "seed": 11, "runs": 8, "controllers": ["linear", "mpc2"],
    "scenario": {"base": "paper", "time_scale": 0.1},
    "factors": {"plant": {"m_L": {"dist": "normal", "mean": 10.0, "sigma": 1.0, "lower": 8.0, "upper": 12.0}}},
    "noise": {"position_sigma_m": 1e-5, "pressure_sigma_Pa": 500.0, "delay_samples": 1},
}
#: How long a test waits for a study to reach a state before it fails [s] (a loaded machine).
WAIT_S = 180.0


def _spec():
    return study_from_mapping(STUDY, origin="engine_test")


def _toml(path: Path) -> Path:
    path.write_text(
        'name = "engine_test"\nseed = 11\nruns = 8\ncontrollers = ["linear", "mpc2"]\n'
        '[scenario]\nbase = "paper"\ntime_scale = 0.1\n'
        '[factors.plant.m_L]\ndist = "normal"\nmean = 10.0\nsigma = 1.0\nlower = 8.0\nupper = 12.0\n'
        '[noise]\nposition_sigma_m = 1e-5\npressure_sigma_Pa = 500.0\ndelay_samples = 1\n',
        encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory, cluster):
    """An uninterrupted run of the study on the 2-worker cluster: its store's deterministic dump."""
    out = tmp_path_factory.mktemp("reference")
    o = run_study(_spec(), out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    assert o.computed == o.planned == 16 and o.task_errors == 0 and o.run_errors == 0
    with StudyStore(out) as s:
        return s.deterministic_dump()


def _wait_rows(folder: Path, at_least: int, until: float):
    while time.monotonic() < until:
        p = folder / "study.sqlite"
        if p.exists():
            try:
                with StudyStore(folder) as s:
                    if s.count() >= at_least:
                        return s.count()
            except Exception:  # the database is being created
                pass
        time.sleep(0.05)
    raise AssertionError(f"no {at_least} rows in {folder} within {WAIT_S} s")


def test_v26_one_and_two_workers_identical_and_rerun_computes_nothing(tmp_path, reference):
    one = tmp_path / "one"
    o = run_study(_spec(), one, workers=1, progress=False, log=lambda m: None)  # embedded cluster
    assert (o.planned, o.computed, o.workers) == (16, 16, 1)
    with StudyStore(one) as s:
        assert s.deterministic_dump() == reference  # identical except the timing fields
        timing = [r["timing"] for r in s.rows()]
    assert all("wall_s" in t and "calc_avg_ms" in t for t in timing)
    again = run_study(_spec(), one, workers=1, progress=False, log=lambda m: None)
    assert (again.already_stored, again.computed, again.workers) == (16, 0, 0)  # no cluster started


def test_v27_worker_killed_mid_study(tmp_path, cluster, reference):
    out = tmp_path / "killed"
    result = {}

    def go():
        result["o"] = run_study(_spec(), out, scheduler=cluster.scheduler_address, progress=False,
                                log=lambda m: None)

    t = threading.Thread(target=go)
    t.start()
    _wait_rows(out, 1, time.monotonic() + WAIT_S)
    with Client(cluster.scheduler_address) as client:
        pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    os.kill(victim, signal.SIGKILL)
    t.join(WAIT_S)
    assert not t.is_alive()
    o = result["o"]
    assert o.lost_retried >= 1  # the run in flight on the killed worker, resubmitted and counted
    assert o.task_errors == 0 and o.run_errors == 0
    with StudyStore(out) as s:
        assert s.count() == 16
        assert s.deterministic_dump() == reference  # every planned run once, as uninterrupted


def test_v27_client_interrupted_then_rerun(tmp_path, cluster, reference):
    study = _toml(tmp_path / "study.toml")
    out = tmp_path / "interrupted"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "hpea_analysis.cli", "study", str(study), "--out",
                             str(out), "--scheduler", cluster.scheduler_address, "--no-progress"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        n = _wait_rows(out, 1, time.monotonic() + WAIT_S)
        proc.send_signal(signal.SIGKILL)  # the client dies without any chance to clean up
        proc.wait(WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    with StudyStore(out) as s:
        stored = s.count()
    assert 1 <= n <= stored < 16, "the client must be killed mid-study"
    o = run_study(_spec(), out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    assert o.already_stored == stored and o.computed == 16 - stored
    with StudyStore(out) as s:
        assert s.count() == 16
        assert s.deterministic_dump() == reference


def test_plan_keys_do_not_depend_on_order_or_workers():
    a, b = plan(_spec()), plan(_spec())
    assert [r.key for r in a] == [r.key for r in b]
    assert len({r.key for r in a}) == len(a) == 16


@pytest.mark.slow
def test_worker_with_other_code_version_stores_nothing(tmp_path):
    """A `dask worker` started on another copy of the package (one comment added to a module the
    result depends on, so its code version differs) computes runs, but the client refuses them:
    every run is counted as a task error and the store stays empty. Without the check its rows
    were stored under the client's version, i.e. silently mixed versions. Real processes: a
    scheduler from LocalCluster(n_workers=0) and a `dask worker` subprocess whose PYTHONPATH puts
    the copy first (the test checks the worker really imported the copy)."""
    import shutil

    import dask
    from distributed import LocalCluster

    other = tmp_path / "other"
    shutil.copytree(ROOT / "hpea_analysis", other / "hpea_analysis",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    with open(other / "hpea_analysis" / "sim" / "result.py", "a", encoding="utf-8") as fh:
        fh.write("\n# another version of the code\n")
    spec = study_from_mapping({"name": "versions", "seed": 3, "runs": 2, "controllers": ["linear"],
                               "scenario": {"base": "paper", "time_scale": 0.05}}, origin="versions")
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cl = LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None)
    env = dict(os.environ, PYTHONPATH=str(other))
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", cl.scheduler_address,
                               "--nworkers", "1", "--nthreads", "1", "--no-dashboard"], env=env,
                              cwd=tmp_path,  # `python -m` puts its working directory first on sys.path
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with Client(cl.scheduler_address) as c:
            c.wait_for_workers(1, timeout=WAIT_S)
            where = c.run(lambda: __import__("hpea_analysis").__file__)
            assert all(str(other) in f for f in where.values()), where
        messages = []
        o = run_study(spec, tmp_path / "out", scheduler=cl.scheduler_address, progress=False,
                      log=messages.append)
        assert o.planned == 2 and o.computed == 0 and o.task_errors == 2
        assert any("code version" in m and "not stored" in m for m in messages), messages
        with StudyStore(tmp_path / "out") as s:
            assert s.count() == 0
    finally:
        worker.terminate()
        worker.wait(60)
        cl.close()
