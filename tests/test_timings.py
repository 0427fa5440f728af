"""Honest timings (issue 12 item 5): the warm-up changes no result, the timing statistics are
what their definitions say, and a fresh process with an empty numba cache times like a warm one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hpea_analysis.analysis import metrics as M
from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.control.registry import build
from hpea_analysis.control.warmup import WARMUP_SAMPLES, warm_up
from hpea_analysis.model.plant import Plant
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.loop import simulate
from hpea_analysis.sim.scenarios import Scenario, Segment

ROOT = Path(__file__).resolve().parent.parent
#: A short scenario: rest, a 20 mm step, one 1 Hz sine cycle (1 s: 100 MPC samples, 1,000 linear).
SHORT = """name = "short"
[[segment]]
type = "hold"
duration_s = 0.1
[[segment]]
type = "step"
to_m = 0.02
duration_s = 0.4
[[segment]]
type = "sine"
amplitude_m = 0.02
frequency_hz = 1.0
duration_s = 0.5
"""
#: Issue 12 item 5: a fresh clone's first calculation times within 1.5x of a second run's.
COLD_WARM_RATIO = 1.5
#: Absolute allowance [ms] on the first call. What the test must catch is a numba compilation
#: inside the timed loop: the issue measured MPC3's first call at 1,162 ms on a fresh clone, and a
#: compilation of even one small kernel costs well over 100 ms. What it must not catch is the
#: machine: CI ran this test beside another pytest worker on 2 cores and the cold first MPC3 call
#: took 0.43 ms against a warm maximum of 0.26 ms (an operating-system stall or a cold CPU cache in
#: the new process, not a compilation). 20 ms sits far below any compilation and far above such
#: stalls; the earlier 10 us allowance failed CI on exactly that case.
COLD_ABS_FLOOR_MS = 20.0
#: Pairs of (cold, warm) runs tried before the median check fails (see the test's docstring).
COLD_PAIRS = 3


def test_timing_statistics_follow_their_definitions():
    """Median, p99, p99.9 with numpy's linear interpolation (h = (n - 1) q) on 1..1000 ms by
    hand: median 500.5, p99 = 990.01 (h = 989.01), p99.9 = 999.001 (h = 998.001)."""
    r = SimpleNamespace(calc_ns=np.arange(1, 1001, dtype=np.int64) * 1_000_000)
    assert M.calc_median_ms(r) == pytest.approx(500.5, rel=1e-12)
    assert M.calc_p99_ms(r) == pytest.approx(990.01, rel=1e-12)
    assert M.calc_p999_ms(r) == pytest.approx(999.001, rel=1e-12)
    assert M.calc_max_ms(r) == 1000.0 and M.calc_first_ms(r) == 1.0


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_warm_up_changes_no_result(name):
    """The same run with and without a warm-up before it gives identical arrays (exactly: the
    warm-up touches only throw-away objects and the kernels are pure)."""
    sc = Scenario((Segment("hold", 0.05), Segment("step", 0.15, to=0.01)), name="warm-up check")
    a = simulate(Plant(TABLE1), build(name, TABLE1), sc)
    w = warm_up(name, TABLE1)
    b = simulate(Plant(TABLE1), build(name, TABLE1), sc)
    assert w.samples == WARMUP_SAMPLES and sum(w.statuses.values()) == WARMUP_SAMPLES
    for field in ("x_p", "F_p", "F_e", "u_v"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert a.status == b.status and a.counters["fallbacks"] == b.counters["fallbacks"]


def test_warm_up_needs_a_sample():
    with pytest.raises(ValueError, match="at least one"):
        warm_up("linear", TABLE1, samples=0)


def _simulate(name: str, scenario: Path, out: Path, cache: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, "-m", "hpea_analysis", "simulate", "--controller", name, "--scenario",
                    str(scenario), "--out", str(out), "--no-progress"], check=True, env=env,
                   capture_output=True, text=True, timeout=600)
    return json.loads(out.read_text(encoding="utf-8"))


@pytest.mark.slow
@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_cold_start_times_like_a_second_run(name, tmp_path):
    """A fresh interpreter with an EMPTY numba cache, then a second run on the filled cache.

    Statistics (stated, as the machine is shared): the median per-sample time, which a slow
    call or an operating-system stall cannot move, within 1.5x; and the cold run's first call
    against the largest warm-run call after its first, plus COLD_ABS_FLOOR_MS: a cold start
    (numba compilation, about 1-5 s per controller without the warm-up) lands in the first call
    and is hundreds of milliseconds at least, while a stall of the shared machine, which can land
    in any call of either run, is well under the allowance.
    The mean and the plain maximum are not compared: on this shared machine the same warm
    MPC1 run gave means of 1.4-6.7 ms within minutes.
    The medians are of 100 samples, about 10 ms of calculation, so the other pytest worker's
    load during one run moves them (`make test` on 2 cores: MPC2's cold median 0.142 ms
    against a warm 0.093 ms, on 2026-12-15, in a run where every other check passed). So a pair
    (cold run on a new empty cache, then a warm run) is repeated, at most COLD_PAIRS times, until
    one pair's medians are within 1.5x: a cold start that is systematically slower fails every
    pair; each cold run's first call is checked in every pair.
    """
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT, encoding="utf-8")
    pairs = []
    for k in range(COLD_PAIRS):
        cache = tmp_path / f"numba_cache_{k}"
        cache.mkdir()
        cold = _simulate(name, scenario, tmp_path / f"cold{k}.json", cache)
        warm = _simulate(name, scenario, tmp_path / f"warm{k}.json", cache)
        assert any(cache.rglob("*.nbi")), "the cold run filled the empty numba cache"
        assert cold["rmse_mm"] == warm["rmse_mm"]
        assert cold["calc_first_ms"] <= COLD_WARM_RATIO * warm["calc_max_warm_ms"] + COLD_ABS_FLOOR_MS, (cold, warm)
        pairs.append((cold["calc_median_ms"], warm["calc_median_ms"]))
        if cold["calc_median_ms"] <= COLD_WARM_RATIO * warm["calc_median_ms"]:
            break
    else:
        pytest.fail(f"cold median above {COLD_WARM_RATIO}x the warm one in all {COLD_PAIRS} pairs "
                    f"(cold, warm) [ms]: {pairs}")
