"""``hpea falsify`` (hpea_analysis.study.falsify) on a real embedded Dask cluster (loopback): a
requirement set tight on purpose is falsified, its counterexample replays through ``hpea
simulate`` to the same robustness, the F_e bound is never falsified, a rerun computes nothing and
a changed spec is refused."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hpea_analysis.cli import main
from hpea_analysis.study.falsify import (FalsifyError, falsification_table, falsify_from_mapping,
                                         load_falsify, run_falsification)
from hpea_analysis.study.falsify_run import NoiseFileError, load_noise

ROOT = Path(__file__).resolve().parents[1]

TIGHT_REQUIREMENTS = '''
name = "tight"
[[requirement]]
name = "fe_bound"
kind = "safety"
source = "paper, Table 1"
unit = "N"
formula = "always(abs(F_e) <= F_e_max)"
[[requirement]]
name = "tight_tracking"
kind = "performance"
source = "ours (tight on purpose: 1 mm over a run with steps of up to 130 mm)"
unit = "m"
formula = "always(abs(e) <= 0.001)"
'''

# a short family member (about 1.5 s), two controllers, two trials per search
TIGHT_SPEC = '''
name = "tight"
seed = 7
controllers = ["linear", "mpc3"]
requirements = "tight_req.toml"
budget = 2
parallel = 2
startup = 1
[family]
n_steps = 1.0
step_hold_s = 0.3
sine1_s = 0.5
sine4_s = 0.25
pause_s = 0.1
rest_s = 0.1
sine1_level_rel = 0.0
sine4_level_rel = 0.0
[plant]
m_L = [8.0, 12.0]
[noise]
position_sigma_m = [0.0, 2e-5]
delay_samples = [0, 1]
'''


@pytest.fixture(scope="module")
def falsified(tmp_path_factory):
    folder = tmp_path_factory.mktemp("falsify")
    (folder / "tight_req.toml").write_text(TIGHT_REQUIREMENTS)
    (folder / "tight.toml").write_text(TIGHT_SPEC)
    spec = load_falsify(folder / "tight.toml")
    out = folder / "out"
    outcome = run_falsification(spec, out, workers=1, progress=False, log=lambda m: None)
    return folder, out, outcome, json.loads((out / "falsification.json").read_text())


def test_tight_requirement_is_falsified_and_fe_bound_is_not(falsified):
    _, out, outcome, doc = falsified
    assert outcome.computed == 8 and outcome.task_errors == 0  # 2 controllers x 2 requirements x 2
    for c in ("linear", "mpc3"):
        tight, fe = doc["table"][c]["tight_tracking"], doc["table"][c]["fe_bound"]
        assert tight["falsified"] and tight["min_robustness"] < -0.01  # steps of up to 130 mm
        assert tight["runs"] == 4  # every run of the controller counts for every requirement
        assert not fe["falsified"] and fe["min_robustness"] >= 0.0 and "counterexample" not in fe
        for p in tight["counterexample"].values():
            assert (out / p).is_file()
    table = falsification_table(out)
    assert table["never_falsified"] == ["fe_bound"]
    assert table["rows"][1]["cells"]["mpc3"]["falsified"]


@pytest.mark.parametrize("controller", ["linear", "mpc3"])
def test_counterexample_replays_to_the_same_robustness(falsified, controller, tmp_path):
    folder, out, _, doc = falsified
    cell = doc["table"][controller]["tight_tracking"]
    cx = {k: out / v for k, v in cell["counterexample"].items()}
    result = tmp_path / "r.json"
    code = main(["simulate", "--controller", controller, "--scenario", str(cx["scenario"]),
                 "--params", str(cx["params"]), "--noise", str(cx["noise"]),
                 "--requirements", str(folder / "tight_req.toml"), "--out", str(result), "--no-progress"])
    assert code == 0
    rob = json.loads(result.read_text())["robustness"]
    # the same inputs on the same code: the same run, bit for bit
    assert rob["tight_tracking"] == cell["min_robustness"] < 0


def test_replay_counterexample_in_process(falsified):
    from hpea_analysis.study.falsify import replay_counterexample

    _, out, _, doc = falsified
    result, rob = replay_counterexample(out, "linear", "tight_tracking")
    assert result.completed
    assert rob["tight_tracking"] == doc["table"]["linear"]["tight_tracking"]["min_robustness"]


def test_rerun_computes_nothing_and_a_changed_spec_is_refused(falsified, capsys):
    folder, out, _, _ = falsified
    again = run_falsification(load_falsify(folder / "tight.toml"), out, workers=1, progress=False,
                              log=lambda m: None)
    assert again.computed == 0 and again.already_stored == 8
    changed = folder / "changed.toml"
    changed.write_text(TIGHT_SPEC.replace("seed = 7", "seed = 8"))
    assert main(["falsify", str(changed), "--out", str(out), "--no-progress"]) == 2
    assert "falsified with other seed" in capsys.readouterr().err


@pytest.mark.parametrize("edit, words", [
    (("budget = 2", "budget = 0"), "budget = 0"),
    (("m_L = [8.0, 12.0]", "m_X = [8.0, 12.0]"), "plant.m_X: not a plant parameter"),
    (("n_steps = 1.0", "n_stepz = 1.0"), "family.n_stepz: unknown family parameter"),
    (('"linear", ', '"lineer", '), "unknown controller 'lineer'"),
])
def test_bad_spec_is_one_line(tmp_path, edit, words):
    (tmp_path / "tight_req.toml").write_text(TIGHT_REQUIREMENTS)
    f = tmp_path / "s.toml"
    f.write_text(TIGHT_SPEC.replace(*edit))
    with pytest.raises(FalsifyError) as exc:
        load_falsify(f)
    assert str(exc.value).startswith(str(f)) and words in str(exc.value) and "\n" not in str(exc.value)


def test_noise_file_is_checked(tmp_path):
    f = tmp_path / "n.toml"
    f.write_text("seed = [1, 2]\n[noise]\nposition_sigma_m = -1.0\n")
    with pytest.raises(NoiseFileError, match="position_sigma_m = -1.0"):
        load_noise(f)
    f.write_text("seed = [1, 2]\n[noise]\ndelay_samples = 2\n")
    noise, seed = load_noise(f)
    assert noise.delay_samples == 2 and seed == (1, 2)


def test_shipped_spec_loads():
    spec = load_falsify(ROOT / "studies" / "falsify.toml")
    assert set(spec.controllers) == {"mpc1", "mpc2", "mpc3", "linear", "ofmpc"}
    assert "fe_bound" in spec.requirements.names
    assert math.isfinite(spec.budget) and len(spec.searches) == 5 * len(spec.requirements.names)
    assert {d.group for d in spec.dimensions} == {"family", "plant", "noise"}
