"""CLI basics (issue 12 item 6): --version, ``python -m hpea_analysis``, ``hpea scenarios``,
``hpea params`` with descriptions, ``hpea audit`` writes only where asked, the progress bar."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hpea_analysis
from hpea_analysis.cli import ProgressController, main, shipped_scenarios
from hpea_analysis.control.registry import build
from hpea_analysis.model.plant import Plant
from hpea_analysis.params import TABLE1, param_table
from hpea_analysis.sim.loop import simulate
from hpea_analysis.sim.scenarios import Scenario, Segment, load_scenario

ROOT = Path(__file__).resolve().parent.parent


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"hpea {hpea_analysis.__version__}"


def test_python_dash_m_is_hpea():
    """``python -m hpea_analysis`` runs the same parser (its --version and its usage errors)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    v = subprocess.run([sys.executable, "-m", "hpea_analysis", "--version"], capture_output=True,
                       text=True, env=env, timeout=120)
    assert v.returncode == 0 and v.stdout.strip() == f"hpea {hpea_analysis.__version__}"
    bad = subprocess.run([sys.executable, "-m", "hpea_analysis", "no-such-command"], capture_output=True,
                         text=True, env=env, timeout=120)
    assert bad.returncode == 2 and "usage: hpea" in bad.stderr


def test_shipped_scenarios_are_the_repository_ones():
    """The package ships scenarios/*.toml as package data, byte for byte (one content)."""
    shipped = {p.name: p.read_bytes() for p in shipped_scenarios()}
    repo = {p.name: p.read_bytes() for p in sorted((ROOT / "scenarios").glob("*.toml"))}
    assert shipped == repo and "paper.toml" in shipped


def test_scenarios_lists_every_segment(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for path in shipped_scenarios():
        sc = load_scenario(path)
        assert f"{path.stem}: " in out
        assert f"({len(sc.segments)} segments" in out
    # the paper scenario's segments by hand (scenarios/paper.toml)
    assert "1.5 s step to 50 mm (step +A)" in out and "2 s sine 20 mm at 4 Hz (sine 4 Hz)" in out


def test_params_prints_descriptions(capsys):
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split() == ["name", "value", "unit", "source", "description"]
    for row in param_table(TABLE1):
        line = next(ln for ln in out.splitlines() if ln.startswith(f"{row['name']} "))
        assert line.rstrip().endswith(row["description"]), row["name"]
    assert "[mpc2]" in out and "[linear]" in out


def test_audit_without_out_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["audit"]) == 0
    assert "Discrepancies" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []


def test_progress_wrapper_changes_no_result():
    """A run through :class:`ProgressController` (bar shown at once) equals one without; the
    bar counts every controller sample."""
    sc = Scenario((Segment("hold", 0.05), Segment("step", 0.25, to=0.01)), name="progress")
    a = simulate(Plant(TABLE1), build("linear", TABLE1), sc)
    stream = io.StringIO()
    w = ProgressController(build("linear", TABLE1), a.counters["n_ctrl_samples"], True, delay_s=0.0,
                           stream=stream)
    b = simulate(Plant(TABLE1), w, sc)
    assert w._bar.n == a.counters["n_ctrl_samples"]  # 300 samples of 1 ms, whole multiples of the step
    w.close()
    assert "simulate linear" in stream.getvalue()
    for field in ("x_p", "F_p", "F_e", "u_v"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert b.controller == "linear"


def test_closed_pipe_ends_quietly():
    """``hpea scenarios | head``: the reader has left before hpea writes (its end of the pipe is
    closed before the process starts, so the first write fails with EPIPE); hpea ends with 141
    (128 + SIGPIPE, what a shell reports) and no traceback on stderr."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r, w = os.pipe()
    os.close(r)  # nobody will read
    try:
        proc = subprocess.run([sys.executable, "-m", "hpea_analysis", "scenarios"], stdout=w,
                              stderr=subprocess.PIPE, env=env, timeout=120)
    finally:
        os.close(w)
    err = proc.stderr.decode()
    assert proc.returncode == 141, err
    assert "Traceback" not in err and err == ""


def test_start_outside_the_stroke_names_the_start(tmp_path, capsys):
    """A scenario starting at 0.2 m (the stroke is +/-0.15 m, Table 1 L_S = 0.3 m): the message
    names the rest position, not a sample of x_d."""
    sc = tmp_path / "s.toml"
    sc.write_text('name = "outside"\nstart_m = 0.2\n[[segment]]\ntype = "hold"\nduration_s = 0.1\n')
    assert main(["simulate", "--controller", "linear", "--scenario", str(sc), "--out", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rest position x_d = 0.2 m" in err
    assert not (tmp_path / "r.json").exists()


def test_one_step_run_has_metrics(tmp_path):
    """A scenario of one plant step (0.5 ms, Table 1 dt_plant): the run completes, its metrics are
    defined (zero error at rest), exit 0."""
    sc = tmp_path / "s.toml"
    sc.write_text('[[segment]]\ntype = "hold"\nduration_s = 0.0005\n')
    out = tmp_path / "r.json"
    assert main(["simulate", "--controller", "linear", "--scenario", str(sc), "--out", str(out)]) == 0
    import json
    doc = json.loads(out.read_text())
    assert doc["rmse_mm"] == 0.0 and doc["completed"] is True
