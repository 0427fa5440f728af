"""tools/newcomer_times.py: its table, its Ctrl-C probe and its exit status."""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parent.parent / "tools" / "newcomer_times.py"


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("newcomer_times", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _result(commit, report_s, rc=0):
    return {"rev": commit, "commit": commit, "seconds": {"make report": report_s, "hpea --version": 0.36},
            "returncode": {"make report": rc, "hpea --version": 0}, "ctrl_c": {"returncode": 130, "stderr_lines": 1}}


def test_the_table_puts_each_revision_beside_the_goal(tool):
    lines = tool._table([_result("aaa", 412.0), _result("bbb", 170.5)]).splitlines()
    # the goals are the issue's: 3 min for make report, 0.5 s for hpea --version
    cells = [[c.strip() for c in line.split("|")[1:-1]] for line in lines]
    assert cells[0] == ["step", "goal [s]", "aaa [s]", "bbb [s]"]
    assert cells[2] == ["make report", "180.0", "412.0", "170.5"]
    assert cells[-1] == ["Ctrl-C: exit status, stderr lines", "130, 1", "130, 1", "130, 1"]


def test_the_ctrl_c_probe_sees_one_line_and_130(tool, tmp_path):
    hpea = shutil.which("hpea", path=str(Path(sys.executable).parent))
    assert hpea, "the package's console script beside this interpreter"
    # 2 s in, the command is inside its run (MPC1 on the paper scenario takes tens of seconds), so
    # this tests the probe, not the interpreter's start: a signal 0.3 s in on a loaded machine can
    # land before the command's handler exists (measured: exit -2, a 20-line traceback).
    # tests/test_cli_start.py asserts the contract on the command itself.
    assert tool._interrupt(hpea, tmp_path, {"PATH": str(Path(sys.executable).parent)}, after_s=2.0) == {
        "returncode": 130, "stderr_lines": 1, "finished_first": False}


def test_a_failed_step_makes_the_tool_fail(tool, monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(tool, "measure", lambda rev, skip: _result(rev, 99.0, rc=2))
    out = tmp_path / "t.json"
    assert tool.main(["--rev", "x", "--out", str(out)]) == 1
    assert '"make report": 99.0' in out.read_text()
    assert "| make report" in capsys.readouterr().out
