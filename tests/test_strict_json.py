"""Strict JSON everywhere (issue 12 item 3; V28): one cleaner, NaN/inf as ``null`` with a reason.

Every JSON file the suite writes parses with a parser that refuses the non-standard constants
``NaN``, ``Infinity``, ``-Infinity``, and holds no string standing for a number ("nan", "inf").
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hpea_analysis.files import NONFINITE_REASONS, REASON_SUFFIX, canonical_json, json_clean, write_json

ROOT = Path(__file__).resolve().parents[1]

#: Strings that stand for a non-finite number; none may appear as a JSON string value.
NUMBER_WORDS = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}


def _refuse(name):
    raise ValueError(f"non-standard JSON constant {name}")


def strict_load(text: str):
    """``json.loads`` refusing NaN/Infinity, and checking no string value spells a number word."""
    doc = json.loads(text, parse_constant=_refuse)
    bad = [path for path, v in _leaves(doc) if isinstance(v, str) and v.strip().lower() in NUMBER_WORDS]
    assert not bad, f"string values standing for non-finite numbers at {bad[:5]}"
    return doc


def _leaves(obj, path=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, f"{path}/{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{path}/{i}")
    else:
        yield path, obj


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}


def test_strict_load_refuses_what_python_writes_by_default():
    # the checker itself can fail: json.dumps' default output and the old "nan" strings
    with pytest.raises(ValueError, match="NaN"):
        strict_load(json.dumps({"a": math.nan}))
    with pytest.raises(ValueError, match="Infinity"):
        strict_load(json.dumps([-math.inf]))
    with pytest.raises(AssertionError, match="/a"):
        strict_load(json.dumps({"a": "nan"}))


def test_json_clean_conventions():
    class Obj:
        def to_json(self):
            return {"a": np.float32(0.5), "b": np.float64("nan")}

    doc = json_clean({1: (np.int64(2), np.bool_(True)), "arr": np.array([1.0, np.nan, np.inf]),
                      "p": Path("/x"), "o": Obj(), "low": -math.inf, "hi": np.float64(np.inf)})
    # expected values written by hand from the convention in files.py's docstring
    assert doc == {"1": [2, True], "arr": [1.0, None, None], "p": "/x",
                   "o": {"a": 0.5, "b": None, "b_reason": "not a number"},
                   "low": None, "low_reason": "negative infinity",
                   "hi": None, "hi_reason": "positive infinity"}
    assert REASON_SUFFIX == "_reason" and set(NONFINITE_REASONS) == {"nan", "inf", "-inf"}
    assert strict_load(canonical_json(doc)) == doc


def test_producer_reason_is_kept_and_finite_values_untouched():
    doc = json_clean({"calc_max_ms": math.nan, "calc_max_ms_reason": "no samples", "x": 1.5,
                      "x_reason": "kept as given"})
    assert doc == {"calc_max_ms": None, "calc_max_ms_reason": "no samples", "x": 1.5,
                   "x_reason": "kept as given"}


def test_canonical_json_is_sorted_indented_and_newline_terminated(tmp_path):
    path = tmp_path / "d.json"
    write_json(path, {"b": 1, "a": [math.nan]})
    assert path.read_text(encoding="utf-8") == '{\n  "a": [\n    null\n  ],\n  "b": 1\n}\n'


def test_simulate_result_is_strict_json_with_reasons(tmp_path):
    # a run of a single controller sample (two plant steps of 0.5 ms, a 1 ms controller):
    # the warm-call maximum (calls after the first) has no sample, so it is NaN in the summary
    scen = tmp_path / "s.toml"
    scen.write_text('[[segment]]\ntype = "hold"\nduration_s = 0.001\n', encoding="utf-8")
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "hpea_analysis.cli", "simulate", "--controller", "linear",
                           "--scenario", str(scen), "--out", str(out)], capture_output=True, text=True,
                          env=_env(), cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    res = strict_load(out.read_text(encoding="utf-8"))
    assert res["calc_max_warm_ms"] is None
    assert res["calc_max_warm_ms_reason"] == NONFINITE_REASONS["nan"]


@pytest.fixture(scope="module")
def quick_report(shared_quick_report):
    """The session's one ``hpea report --quick`` folder (tests/conftest.py)."""
    return shared_quick_report


@pytest.mark.slow
def test_every_report_json_file_is_strict(quick_report):
    files = sorted(quick_report.glob("*.json"))
    assert {"results.json", "timings.json"} <= {f.name for f in files}
    for f in files:
        leaves = dict(_leaves(strict_load(f.read_text(encoding="utf-8"))))
        for path, v in leaves.items():
            if path.endswith(REASON_SUFFIX) and path[:-len(REASON_SUFFIX)] in leaves:
                assert leaves[path[:-len(REASON_SUFFIX)]] is None or not isinstance(v, str), (f.name, path)
    assert not list(quick_report.glob(".*.tmp")), "temporary files left by the report"
