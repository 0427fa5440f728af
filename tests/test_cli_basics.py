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
