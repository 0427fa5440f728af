"""Faults of the study and tuning engine met with one line (issue 29 parts 2 and 3).

Everything here is real: SQLite files damaged on disk, Dask schedulers and workers started as
``dask scheduler`` / ``dask worker`` subprocesses on free loopback ports (or the module's
two-worker ``LocalCluster``, ``tests/conftest.py``), processes killed with SIGKILL, sockets
that listen but are no Dask scheduler. Each case must end in one line and a stated exit status,
never a traceback, a silent hang or an exit 0 with lost results.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
from distributed import Client

from hpea_analysis.cli import main
from hpea_analysis.study import cluster as cluster_mod
from hpea_analysis.study import planning
from hpea_analysis.study.cluster import EXIT_CLUSTER, ClusterError, parse_scheduler_address
from hpea_analysis.study.engine import run_study
from hpea_analysis.study.plan import plan
from hpea_analysis.study.planning import fast_plan
from hpea_analysis.study.spec import StudyError, load_study, study_from_mapping
from hpea_analysis.study.store import STORE_NAME, StoreError, StudyStore
from hpea_analysis.study.tune import TUNE_DB, run_tuning
from hpea_analysis.study.tune_spec import tune_from_mapping

ROOT = Path(__file__).resolve().parents[1]
DASK = str(Path(sys.executable).with_name("dask"))
#: How long a test waits for a process or a study to reach a state [s] (a loaded machine).
WAIT_S = 180.0
#: 0.3 s of the paper-like scenario's 11 s.
TIME_SCALE = 0.3 / 11.0

STUDY_TOML = ('name = "faults"\nseed = 7\nruns = 2\ncontrollers = ["linear", "mpc2"]\n'
              '[scenario]\nbase = "paper"\ntime_scale = 0.0272727\n')


def _study(runs: int = 2, time_scale: float = TIME_SCALE, **extra) -> dict:
    return {"name": "faults", "seed": 7, "runs": runs, "controllers": ["linear", "mpc2"],
            "scenario": {"base": "paper", "time_scale": time_scale},
            "factors": {"plant": {"m_L": {"dist": "uniform", "lower": 9.0, "upper": 11.0}}}, **extra}


def _quiet():
    return dict(progress=False, log=lambda m: None)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("hpea: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


class _Scheduler:
    """A ``dask scheduler`` subprocess on a free loopback port (killed at the end)."""

    def __init__(self):
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port",
                                        str(self.port), "--dashboard-address", ":0", "--no-show"],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        until = time.monotonic() + WAIT_S
        while time.monotonic() < until:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1).close()
                return
            except OSError:
                time.sleep(0.2)
        raise AssertionError("dask scheduler did not start")

    def add_worker(self):
        self.procs.append(subprocess.Popen([DASK, "worker", self.address, "--nthreads", "1",
                                            "--nworkers", "1", "--no-dashboard"],
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    def kill_scheduler(self):
        self.procs[0].send_signal(signal.SIGKILL)
        self.procs[0].wait(WAIT_S)

    def close(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(WAIT_S)


@pytest.fixture
def scheduler():
    s = _Scheduler()
    yield s
    s.close()


# ------------------------------------------------------------------ part 2: limits and plan

def test_horizon_beyond_the_limit_is_refused_before_anything_runs(tmp_path, capsys):
    study = tmp_path / "big.toml"
    study.write_text(STUDY_TOML.replace('["linear", "mpc2"]', '["mpc3"]')
                     + "[settings.mpc3]\nN_p = 100000\n", encoding="utf-8")
    out = tmp_path / "out"
    assert main(["study", str(study), "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "N_p = 100000" in line and "MAX_N_P" in line and str(study) in line
    assert not (out / STORE_NAME).exists()  # nothing ran, no error rows stored


#: MPC3's prediction model has the pneumatic-force lag -kappa = -70 1/s (Table 1); forward
#: Euler (13) keeps it stable only while |1 - 70 T_s| < 1, i.e. T_s < 2/70 = 0.0286 s.
@pytest.mark.parametrize("Ts", [0.05, 1.0, 10.0])
def test_a_period_euler_cannot_keep_stable_is_refused_naming_ts(tmp_path, capsys, Ts):
    study = tmp_path / "slow.toml"
    study.write_text(STUDY_TOML.replace('["linear", "mpc2"]', '["mpc3"]')
                     + f"[settings.mpc3]\nTs = {Ts}\n", encoding="utf-8")
    out = tmp_path / "out"
    assert main(["study", str(study), "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"Ts = {Ts}" in line and "Euler" in line and "choose Ts < 0.0286 s" in line
    assert "R1" not in line and "Hessian" not in line
    assert not (out / STORE_NAME).exists()
    params = tmp_path / "p.toml"
    params.write_text(f"[mpc3]\nTs = {Ts}\n", encoding="utf-8")
    assert main(["simulate", "--controller", "mpc3", "--params", str(params),
                 "--out", str(tmp_path / "r.json")]) == 2
    assert "choose Ts < 0.0286 s" in _one_line(capsys.readouterr().err)


def test_prediction_check_names_the_mode_and_keeps_table1_periods():
    from dataclasses import replace as dc_replace

    from hpea_analysis.analysis.prediction import check_settings_model
    from hpea_analysis.control.settings import MPC3Settings, OFMPCSettings
    from hpea_analysis.params import TABLE1, ParameterError
    with pytest.raises(ParameterError, match=r"mode at -70 1/s .* choose Ts < 0\.0286 s"):
        check_settings_model(dc_replace(MPC3Settings(), Ts=0.03), TABLE1)
    with pytest.raises(ParameterError, match=r"\[ofmpc\] Ts = 0\.03 s"):  # MPC3's model
        check_settings_model(dc_replace(OFMPCSettings(), Ts=0.03), TABLE1)
    for s in (MPC3Settings(), OFMPCSettings(), dc_replace(MPC3Settings(), Ts=0.02)):
        check_settings_model(s, TABLE1)  # |1 - 70 Ts| < 1: stable, nothing raised


@pytest.mark.parametrize("name, runs", [("monte_carlo", 60), ("trajectory_family", 12), ("small", 6)])
def test_fast_plan_is_the_plan(name, runs):
    """The cheaper plan gives exactly plan.plan's runs (inputs, order, keys)."""
    spec = replace(load_study(ROOT / "studies" / f"{name}.toml"), runs=runs)
    assert fast_plan(spec) == plan(spec)


def test_fast_plan_refuses_a_case_outside_the_stroke_as_plan_does():
    doc = _study(runs=3)
    doc["factors"] = {"scenario": {"scale": {"dist": "uniform", "lower": 5.0, "upper": 6.0}}}
    spec = study_from_mapping(doc, origin="stroke")
    with pytest.raises(StudyError) as slow:
        plan(spec)
    with pytest.raises(StudyError) as fast:
        fast_plan(spec)
    assert str(fast.value) == str(slow.value) and "stroke" in str(fast.value)


@pytest.mark.parametrize("field, lower, upper, words", [
    ("K", 1.5, 1.8, "ratio of specific heats"),  # K_MAX = 5/3 (params.py): some draws beyond it
    ("lambda_1", -2.0, -1.5, "orifice area (7) is negative"),  # Table 1's lambda_1 = 0.585
])
def test_fast_plan_keeps_the_physics_errors_of_plan(field, lower, upper, words):
    from hpea_analysis import params as params_module
    original = params_module._check_physics
    doc = _study(runs=6)
    doc["factors"] = {"plant": {field: {"dist": "uniform", "lower": lower, "upper": upper}}}
    spec = study_from_mapping(doc, origin="physics")
    with pytest.raises(StudyError) as slow:
        plan(spec)
    with pytest.raises(StudyError) as fast:
        fast_plan(spec)
    assert str(fast.value) == str(slow.value) and words in str(fast.value)
    assert params_module._check_physics is original  # the planning memo is undone


def test_planning_says_how_far_it_is(monkeypatch):
    monkeypatch.setattr(planning, "PROGRESS_EVERY_S", 0.0)
    monkeypatch.setattr(planning, "LARGE_PLAN_CASES", 1)
    lines = []
    fast_plan(study_from_mapping(_study(runs=3), origin="p"), lines.append)
    assert "planning 3 cases x 2 controllers" in lines[0]
    assert any("planning: 3 of 3 cases" in ln for ln in lines)


# ------------------------------------------------------------------ part 3: addresses, cluster

@pytest.mark.parametrize("address", ["foo", "tcp://", "http://x:1", "localhost:abc",
                                     "127.0.0.1:99999", "tcp://:8786", "a b:1"])
def test_unparsable_scheduler_address_exit_2(tmp_path, capsys, address):
    study = tmp_path / "s.toml"
    study.write_text(STUDY_TOML, encoding="utf-8")
    assert main(["study", str(study), "--out", str(tmp_path / "o"), "--scheduler", address]) == 2
    assert "--scheduler" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_parsed_addresses():
    assert parse_scheduler_address("127.0.0.1:8786") == "tcp://127.0.0.1:8786"
    assert parse_scheduler_address("tcp://localhost:1") == "tcp://localhost:1"


def test_closed_port_and_unknown_host_one_line_within_the_timeout(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cluster_mod, "CONNECT_TIMEOUT_S", 3.0)
    study = tmp_path / "s.toml"
    study.write_text(STUDY_TOML, encoding="utf-8")
    for address, needle in ((f"127.0.0.1:{_free_port()}", "cannot connect"),
                            ("no-such-host.invalid:8786", "unknown host")):
        t0 = time.monotonic()
        assert main(["study", str(study), "--out", str(tmp_path / "o"), "--scheduler", address,
                     "--no-progress"]) == EXIT_CLUSTER
        assert time.monotonic() - t0 < 30.0
        err = capsys.readouterr().err
        assert needle in _one_line(err) and "connecting to the scheduler" in err


def test_port_that_is_not_a_dask_scheduler(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cluster_mod, "CONNECT_TIMEOUT_S", 2.0)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []
    stop = threading.Event()

    def accept():  # accepts and says nothing (a hung service)
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                pass

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    try:
        study = tmp_path / "s.toml"
        study.write_text(STUDY_TOML, encoding="utf-8")
        t0 = time.monotonic()
        rc = main(["study", str(study), "--out", str(tmp_path / "o"), "--scheduler",
                   f"127.0.0.1:{srv.getsockname()[1]}", "--no-progress"])
        assert rc == EXIT_CLUSTER and time.monotonic() - t0 < 30.0
        assert "does not answer as a Dask scheduler" in _one_line(capsys.readouterr().err)
    finally:
        stop.set()
        t.join(5)
        for c in held:
            c.close()
        srv.close()


def test_scheduler_without_workers_says_so_then_stops(tmp_path, scheduler, monkeypatch, capsys):
    monkeypatch.setenv("HPEA_WORKER_WAIT_S", "3")
    study = tmp_path / "s.toml"
    study.write_text(STUDY_TOML, encoding="utf-8")
    rc = main(["study", str(study), "--out", str(tmp_path / "o"), "--scheduler", scheduler.address,
               "--no-progress"])
    err = capsys.readouterr().err
    assert rc == EXIT_CLUSTER
    assert "no worker has joined the scheduler" in err
    assert "no Dask worker joined" in _one_line(err)


def test_scheduler_killed_mid_study_one_line_every_finished_run_stored(tmp_path, scheduler, cluster):
    scheduler.add_worker()
    spec = study_from_mapping(_study(runs=8, time_scale=0.1), origin="killed")
    out = tmp_path / "lost"
    result = {}

    def go():
        try:
            run_study(spec, out, scheduler=scheduler.address, **_quiet())
        except BaseException as exc:  # noqa: BLE001 - the test inspects it
            result["exc"] = exc

    t = threading.Thread(target=go)
    t.start()
    until = time.monotonic() + WAIT_S
    while time.monotonic() < until:
        if (out / STORE_NAME).exists():
            with StudyStore(out) as s:
                if s.count() >= 1:
                    break
        time.sleep(0.1)
    scheduler.kill_scheduler()
    t.join(WAIT_S)
    assert not t.is_alive()
    exc = result.get("exc")
    assert isinstance(exc, ClusterError), exc
    assert "lost the Dask scheduler" in str(exc) and "\n" not in str(exc)
    with StudyStore(out) as s:
        stored = s.count()
    assert 1 <= stored < 16
    assert f"{stored} runs finished and stored" in str(exc)
    o = run_study(spec, out, scheduler=cluster.scheduler_address, **_quiet())  # the rest only
    assert (o.already_stored, o.computed, o.task_errors) == (stored, 16 - stored, 0)


def test_worker_killed_during_tuning_evaluation_is_resubmitted(tmp_path, cluster):
    doc = {"name": "tune_faults", "seed": 5, "budget": 2, "repeats": 1, "parallel": 2,
           "timing": "p99", "controllers": ["linear", "mpc2"],
           "training": {"scenarios": ["paper"], "time_scale": TIME_SCALE},
           "heldout": {"scenarios": ["identified"], "time_scale": TIME_SCALE}}
    out = tmp_path / "tune"
    run_tuning(tune_from_mapping(doc, origin="t"), out, scheduler=cluster.scheduler_address, **_quiet())
    # longer held-out runs (not part of the search's definition): only the evaluation reruns
    doc["heldout"] = {"scenarios": ["identified"], "time_scale": 1.0}
    evaluating = threading.Event()
    result = {}

    def log(m):
        if "evaluation runs" in m:
            evaluating.set()

    def go():
        result["o"] = run_tuning(tune_from_mapping(doc, origin="t"), out,
                                 scheduler=cluster.scheduler_address, progress=False, log=log)

    t = threading.Thread(target=go)
    t.start()
    assert evaluating.wait(WAIT_S)
    with Client(cluster.scheduler_address) as client:
        until = time.monotonic() + WAIT_S
        busy = []
        while not busy and time.monotonic() < until:  # a worker running an evaluation run
            busy = [w for w, keys in client.processing().items()
                    if any(str(k).startswith("hpea-eval") for k in keys)]
            time.sleep(0.05)
        assert busy, "no evaluation run seen in flight"
        pids = client.run(os.getpid, workers=busy[:1])
    os.kill(next(iter(pids.values())), signal.SIGKILL)
    t.join(WAIT_S)
    assert not t.is_alive()
    o = result["o"]
    assert o.lost_retried >= 1 and o.task_errors == 0
    assert o.evaluation_runs >= 3  # Table 1 of both controllers and the tuned variant(s), all stored


# ------------------------------------------------------------------ part 3: damaged stores

def _damage(path: Path, how: str) -> None:
    if how == "garbage":
        path.write_bytes(os.urandom(5000))
    elif how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 3])
    elif how == "half-header":
        path.write_bytes(path.read_bytes()[:60])
    elif how == "text":
        path.write_text("not a database\n", encoding="utf-8")


@pytest.fixture(scope="module")
def stored_study(tmp_path_factory, cluster):
    out = tmp_path_factory.mktemp("stored")
    run_study(study_from_mapping(_study(runs=3), origin="stored"), out,
              scheduler=cluster.scheduler_address, **_quiet())
    with StudyStore(out) as s:  # one file: no WAL beside it
        s.con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return out


@pytest.mark.parametrize("how", ["garbage", "truncated", "half-header", "text"])
def test_damaged_study_store_one_line_file_untouched(tmp_path, stored_study, capsys, how):
    out = tmp_path / "d"
    shutil.copytree(stored_study, out)
    db = out / STORE_NAME
    for extra in (out / "study.sqlite-wal", out / "study.sqlite-shm"):
        extra.unlink(missing_ok=True)
    _damage(db, how)
    before = db.read_bytes()
    study = tmp_path / "s.toml"
    study.write_text(STUDY_TOML, encoding="utf-8")
    assert main(["study", str(study), "--out", str(out), "--no-progress"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(db) in line and "left untouched" in line
    assert db.read_bytes() == before  # never overwritten, migrated or deleted


def test_store_of_another_kind_and_a_folder_in_its_place(tmp_path, stored_study):
    other = tmp_path / "other"
    other.mkdir()
    import sqlite3

    with sqlite3.connect(other / STORE_NAME) as con:
        con.execute("CREATE TABLE unrelated (x)")
    with pytest.raises(StoreError, match="without a 'runs' table"):
        StudyStore(other)
    folder = tmp_path / "dir"
    (folder / STORE_NAME).mkdir(parents=True)
    with pytest.raises(StoreError, match="cannot be read"):
        StudyStore(folder)


@pytest.mark.parametrize("how", ["garbage", "truncated"])
def test_damaged_tuning_store_one_line_file_untouched(tmp_path, capsys, how):
    out = tmp_path / "t"
    out.mkdir()
    db = out / TUNE_DB
    import sqlite3

    with sqlite3.connect(db) as con:  # a real optuna-shaped file to damage
        con.execute("CREATE TABLE studies (study_id INTEGER PRIMARY KEY, study_name TEXT)")
        con.executemany("INSERT INTO studies VALUES (?, ?)", [(i, "x" * 200) for i in range(200)])
    _damage(db, how)
    before = db.read_bytes()
    tune = tmp_path / "t.toml"
    tune.write_text('name = "t"\nseed = 1\nbudget = 2\nrepeats = 1\nparallel = 2\ntiming = "p99"\n'
                    'controllers = ["linear"]\n[training]\nscenarios = ["paper"]\ntime_scale = 0.02\n'
                    '[heldout]\nscenarios = ["identified"]\ntime_scale = 0.02\n', encoding="utf-8")
    assert main(["tune", str(tune), "--out", str(out), "--no-progress"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(db) in line and "left untouched" in line
    assert db.read_bytes() == before


def test_out_that_is_a_file_exit_2_for_study_and_tune(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x", encoding="utf-8")
    study = tmp_path / "s.toml"
    study.write_text(STUDY_TOML, encoding="utf-8")
    assert main(["study", str(study), "--out", str(f)]) == 2
    assert "is a file" in _one_line(capsys.readouterr().err)
    assert main(["tune", str(study), "--out", str(f)]) == 2
    assert "is a file" in _one_line(capsys.readouterr().err)


def test_failed_export_leaves_no_temporary_file(tmp_path, stored_study):
    out = tmp_path / "e"
    shutil.copytree(stored_study, out)
    (out / "rows.csv").unlink()
    (out / "rows.csv").mkdir()  # the export cannot replace a folder
    with StudyStore(out) as s, pytest.raises(OSError):
        s.export_csv(out / "rows.csv")
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]


# ------------------------------------------------------------------ part 3: a malformed report

@pytest.mark.parametrize("manifest", ['[1, 2]', '{"inputs": "x"}', '{"inputs": [1]}', '{"inputs": 3}',
                                      'not json{', '"s"', '{"inputs": {"params_hash": [1]}}',
                                      "[" * 100_000])
def test_malformed_previous_manifest_is_not_comparable(tmp_path, manifest):
    from hpea_analysis.report.context import ReportContext
    from hpea_analysis.report.sections.reproducibility import reproducibility_section

    (tmp_path / "manifest.json").write_text(manifest, encoding="utf-8")
    (tmp_path / "results.json").write_text("[1]", encoding="utf-8")
    check = reproducibility_section(ReportContext(previous_dir=tmp_path)).checks[0]
    assert str(check.figure).startswith("not comparable") and check.passed


# ------------------------------------------------------------------ parameters and TOML files

@pytest.mark.parametrize("text, needle", [
    ("K = 1.0\n", "K = 1.0: the ratio of specific heats"),
    ("K = 0.5\n", "K = 0.5: the ratio of specific heats"),
    ("K = 2.5\n", "K = 2.5: the ratio of specific heats"),
    ("lambda_1 = -5.0\n", "orifice area (7) is negative"),
    ("[mpc9]\nN_p = 3\n", "[mpc9]: unknown table"),
    ("a = " + "[" * 100_000 + "\n", "nested 100000 deep"),
])
def test_parameter_files_refused_with_one_line_naming_the_field(tmp_path, capsys, text, needle):
    f = tmp_path / "p.toml"
    f.write_text(text, encoding="utf-8")
    assert main(["params", "--params", str(f)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert needle in line and str(f) in line


def test_deep_study_file_refused_naming_it(tmp_path, capsys):
    f = tmp_path / "deep.toml"
    f.write_text("a = " + "[" * 100_000 + "\n", encoding="utf-8")
    assert main(["study", str(f), "--out", str(tmp_path / "o")]) == 2
    assert str(f) in _one_line(capsys.readouterr().err)


def test_physical_ratios_of_specific_heats_accepted():
    from hpea_analysis.params import TABLE1

    for k in (1.05, 1.3, 1.4, 5.0 / 3.0):
        assert TABLE1.replace(K=k).K == k


@pytest.mark.parametrize("command, spec", [("tune", "studies/tune_small.toml"),
                                           ("falsify", "studies/falsify.toml")])
def test_tune_and_falsify_closed_port_exit_cluster(command, spec, tmp_path, monkeypatch, capsys):
    # the three cluster commands share one frame (study.command.run_cluster_command): an
    # unreachable scheduler is one line and EXIT_CLUSTER (69) for each, as for `hpea study` above
    monkeypatch.setattr(cluster_mod, "CONNECT_TIMEOUT_S", 3.0)
    path = Path(__file__).resolve().parents[1] / spec
    rc = main([command, str(path), "--out", str(tmp_path / "o"), "--scheduler",
               f"127.0.0.1:{_free_port()}", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == EXIT_CLUSTER
    assert "cannot connect" in _one_line(err)
