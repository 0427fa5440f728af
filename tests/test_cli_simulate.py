"""``hpea simulate``: result.json and the time series; bad inputs exit 2 and write nothing."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hpea_analysis.analysis import metrics as M
from hpea_analysis.cli import main
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.scenarios import load_scenario
from hpea_analysis.sim.loop import run

SCEN = """name = "cli"
[[segment]]
type = "hold"
duration_s = 0.05
[[segment]]
type = "step"
to_m = 0.01
duration_s = 0.15
[[segment]]
type = "sine"
amplitude_m = 0.01
frequency_hz = 2.0
duration_s = 0.1
"""

# The JSON keys the issue requires (item 8).
REQUIRED = ("controller", "rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "calc_avg_ms",
            "calc_max_ms", "solver_failures", "fallbacks", "bound_violations")


@pytest.fixture
def scen(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SCEN, encoding="utf-8")
    return p


def test_simulate_writes_result_and_timeseries(tmp_path, scen, capsys):
    out, ts = tmp_path / "result.json", tmp_path / "ts.csv"
    rc = main(["simulate", "--controller", "linear", "--scenario", str(scen), "--out", str(out),
               "--timeseries", str(ts)])
    assert rc == 0
    res = json.loads(out.read_text())
    for k in REQUIRED:
        assert k in res, k
    # the same run in-process: every non-timing figure identical (the run is a pure function)
    direct = M.summary(run("linear", load_scenario(scen), TABLE1))
    for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "solver_failures", "fallbacks",
              "bound_violations"):
        assert res[k] == direct[k], k
    assert res["controller"] == "linear" and res["Ts_ms"] == 1.0
    # the maximum is the larger of the first (cold) call and the largest of the rest
    assert res["calc_max_ms"] == max(res["calc_first_ms"], res["calc_max_warm_ms"])
    with ts.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["t_s", "x_d_m", "x_p_m"]
    assert len(rows) - 1 == int(round(0.3 / TABLE1.dt_plant))  # one row per plant step
    data = np.array(rows[1:], dtype=float)
    e = data[:, 1] - data[:, 2]
    np.testing.assert_allclose(np.sqrt(np.mean(e ** 2)) * 1e3, res["rmse_mm"], rtol=1e-12)
    printed = capsys.readouterr().out
    assert "linear: RMSE" in printed and "first call" in printed


def test_simulate_from_csv_reference(tmp_path):
    ref = tmp_path / "r.csv"
    ref.write_text("t,x_d\n0,0\n0.1,0.005\n0.2,0.005\n", encoding="utf-8")
    out = tmp_path / "o.json"
    assert main(["simulate", "--controller", "linear", "--reference", str(ref), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["n_plant_steps"] == 400


@pytest.mark.parametrize("csv_text, needle", [
    ("t,x_d\n0,0\n0.2,0\n0.1,0\n", "time not strictly increasing"),
    ("t,x_d\n0,0\n0.1,nan\n", "not finite"),
    ("", "empty file"),
])
def test_bad_reference_exits_2_and_writes_nothing(tmp_path, capsys, csv_text, needle):
    ref = tmp_path / "r.csv"
    ref.write_text(csv_text, encoding="utf-8")
    out, ts = tmp_path / "o.json", tmp_path / "ts.csv"
    rc = main(["simulate", "--controller", "linear", "--reference", str(ref), "--out", str(out),
               "--timeseries", str(ts)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("hpea: error: ") and needle in err and err.count("\n") == 1
    assert not out.exists() and not ts.exists()


@pytest.mark.parametrize("toml_text, needle", [
    ('[[segment]]\ntype = "warp"\nduration_s = 1\n', "unknown segment type"),
    ('[[segment]]\ntype = "hold"\nduration_s = -1\n', "duration_s = -1"),
    ('[[segment]]\ntype = "step"\nto_m = 0.5\nduration_s = 1\n', "outside the stroke"),
])
def test_bad_scenario_exits_2_and_writes_nothing(tmp_path, capsys, toml_text, needle):
    p = tmp_path / "s.toml"
    p.write_text(toml_text, encoding="utf-8")
    out = tmp_path / "o.json"
    rc = main(["simulate", "--controller", "linear", "--scenario", str(p), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and not out.exists()


def test_bad_params_and_output_folder_exit_2(tmp_path, scen, capsys):
    bad = tmp_path / "p.toml"
    bad.write_text("m_L = -1.0\n", encoding="utf-8")
    out = tmp_path / "o.json"
    assert main(["simulate", "--controller", "linear", "--scenario", str(scen), "--params", str(bad),
                 "--out", str(out)]) == 2
    assert "m_L = -1.0" in capsys.readouterr().err and not out.exists()
    assert main(["simulate", "--controller", "linear", "--scenario", str(scen), "--out",
                 str(tmp_path / "missing" / "o.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_real_entry_point_has_no_traceback(tmp_path):
    """The installed ``hpea`` script: one error line, exit 2, no traceback."""
    p = tmp_path / "s.toml"
    p.write_text('[[segment]]\ntype = "hold"\nduration_s = nan\n', encoding="utf-8")
    hpea = Path(sys.executable).with_name("hpea")
    proc = subprocess.run([str(hpea), "simulate", "--controller", "linear", "--scenario", str(p),
                           "--out", str(tmp_path / "o.json")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "duration_s = nan" in proc.stderr
    assert not (tmp_path / "o.json").exists()


def test_first_call_and_warm_maximum_from_the_recorded_times():
    # calc_ns as the loop records them: 5 ms, 1 ms, 2 ms -> first 5, rest's max 2, max 5
    class R:
        calc_ns = np.array([5_000_000, 1_000_000, 2_000_000])
    assert M.calc_first_ms(R) == 5.0 and M.calc_max_warm_ms(R) == 2.0 and M.calc_max_ms(R) == 5.0
    R.calc_ns = np.array([3_000_000])
    assert M.calc_first_ms(R) == 3.0 and np.isnan(M.calc_max_warm_ms(R))
    R.calc_ns = np.array([], dtype=np.int64)
    assert np.isnan(M.calc_first_ms(R)) and np.isnan(M.calc_max_ms(R))


def test_simulate_reads_the_controller_table(tmp_path, scen):
    """[linear] K_Pc of the parameter file reaches the controller: the run equals the library
    run with the same settings, and differs from the Table 1 one."""
    from hpea_analysis.control.settings import LinearPDSettings

    f = tmp_path / "p.toml"
    f.write_text("[linear]\nK_Pc = 4000.0\n", encoding="utf-8")
    out = tmp_path / "r.json"
    assert main(["simulate", "--controller", "linear", "--scenario", str(scen), "--params", str(f),
                 "--out", str(out)]) == 0
    got = json.loads(out.read_text())["rmse_mm"]
    same = M.summary(run("linear", load_scenario(scen), TABLE1, settings=LinearPDSettings(K_Pc=4000.0)))
    base = M.summary(run("linear", load_scenario(scen), TABLE1))
    assert got == same["rmse_mm"] and got != base["rmse_mm"]


def test_simulate_old_flat_name_exits_2(tmp_path, scen, capsys):
    f = tmp_path / "old.toml"
    f.write_text("Ts_linear = 0.002\n", encoding="utf-8")
    out = tmp_path / "r.json"
    assert main(["simulate", "--controller", "linear", "--scenario", str(scen), "--params", str(f),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Ts_linear moved: write it as Ts in table [linear]" in err
    assert not out.exists()


def test_simulate_reports_warm_up_and_tail_timings(tmp_path, scen):
    """result.json holds the warm-up (throw-away calls and their statuses, counted), p99.9,
    the median and the count of samples above T_s (issue 12 item 5)."""
    from hpea_analysis.control.warmup import WARMUP_SAMPLES

    out = tmp_path / "r.json"
    assert main(["simulate", "--controller", "mpc3", "--scenario", str(scen), "--out", str(out),
                 "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert res["warm_up"]["samples"] == WARMUP_SAMPLES
    assert sum(res["warm_up"]["statuses"].values()) == WARMUP_SAMPLES
    assert res["calc_median_ms"] <= res["calc_p99_ms"] <= res["calc_p999_ms"] <= res["calc_max_ms"]
    assert 0 <= res["budget_overruns"] <= res["n_ctrl_samples"]
