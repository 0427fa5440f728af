"""``hpea bench PROBE``: the probes the command line offers are those of
:mod:`hpea_analysis.bench.probes`, each runs from the command line and prints its document, and a
bad option is one line and exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hpea_analysis.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def _probe_choices() -> set[str]:
    import argparse

    bench = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices["bench"]
    sub = next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_the_command_line_offers_every_probe_and_no_other():
    from hpea_analysis.bench.probes import PROBES

    assert _probe_choices() == set(PROBES) == {"plant", "forms", "plan", "conditioning", "daqp"}


def test_without_a_probe_bench_keeps_its_options():
    args = build_parser().parse_args(["bench", "--samples", "5", "--no-plant"])
    assert args.probe is None and args.samples == 5 and args.no_plant
    args = build_parser().parse_args(["bench", "conditioning", "--samples", "7"])
    assert args.probe == "conditioning" and args.samples == 7


def test_plant_probe_prints_its_document(capsys):
    assert main(["bench", "plant", "--steps", "2000", "--repeats", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["steps"] == 2000 and doc["repeats"] == 1 and doc["steps_per_s"] > 0
    # the verdict is the goal's (1,000,000 steps/s, issue 14) applied to the figure printed
    assert doc["verdict"] == ("MET" if doc["steps_per_s"] >= doc["goal_steps_per_s"] == 1_000_000 else "NOT MET")
    assert doc["realtime_factor"] == pytest.approx(doc["steps_per_s"] * 0.5e-3, rel=1e-9)  # Table 1: 0.5 ms step


def test_plan_probe_compares_plans_of_the_same_runs(capsys):
    # studies/small.toml: 3 cases planned with both planners must make the same number of runs
    assert main(["bench", "plan", "--spec", str(ROOT / "studies" / "small.toml"), "--cases", "3",
                 "--rounds", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (r,) = doc["rounds"]
    assert r["plan_runs"] == r["fast_plan_runs"] > 0 and doc["cases"] == 3
    assert doc["median"]["ratio"] == pytest.approx(r["plan_ms"] / r["fast_plan_ms"])


def test_daqp_probe_times_three_calls_of_the_same_solves(capsys):
    """The three calls solve the same QPs: same exit flags and answers, each timed."""
    assert main(["bench", "daqp", "--controllers", "mpc3", "--samples", "20", "--rounds", "1", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["controllers"]["mpc3"]
    assert row["same_answers"] is True and row["optimal"] == 20  # MPC3 on DAQP: every sample solves
    assert all(row[k] > 0 for k in ("daqp.solve", "ctypes", "compiled", "own_setup_us"))
    assert 0 <= row["own_solve_us"] <= row["compiled"]  # DAQP's solve is part of the call


@pytest.mark.parametrize("argv, message", [
    (["bench", "daqp", "--controllers", "ofmpc"], "unknown controller ofmpc"),
    (["bench", "plant", "--steps", "0"], "--steps must be >= 1, got 0"),
    (["bench", "plan", "--spec", "no/such.toml"], "--spec: no such study file: no/such.toml"),
    (["bench", "forms", "--horizons", "15,x"], "--horizons: comma-separated integers"),
    (["bench", "forms", "--controllers", "linear"], "unknown controller linear"),
    (["bench", "conditioning", "--samples", "-1"], "--samples must be >= 1, got -1"),
])
def test_a_bad_option_is_one_line_and_exit_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hpea: error: ") and message in err and err.count("\n") == 1


def test_hessian_conditioning_rows_are_the_changes_of_variables_they_name():
    from hpea_analysis.bench.probes import hessian_conditioning
    from hpea_analysis.control.mpc import build_mpc

    m = build_mpc("mpc1")
    rows = hessian_conditioning(m)
    assert [r[0].strip().split(" ")[0] for r in rows] == ["none", "Jacobi", "Ruiz", "per-stage", "rotation", "..."]
    # the first row is the condensed Hessian as solved: its 2-norm condition number (numpy's)
    assert rows[0][1] == pytest.approx(np.linalg.cond(m.qp.H_uu), rel=1e-6) and rows[0][2] == 1.0
    # the rotation is orthogonal: cond(T) = 1 to round-off, and T'HT keeps H's spectrum
    assert rows[3][2] == pytest.approx(1.0, abs=1e-9) and rows[3][1] == pytest.approx(rows[0][1], rel=1e-6)
    # Jacobi scaling of a positive definite matrix leaves a unit diagonal; its condition number
    # is at most n times the best diagonal scaling's (van der Sluis), so it never grows by more
    assert rows[1][1] <= m.qp.H_uu.shape[0] * rows[0][1]
