"""``hpea recertify``: stored rows rerun on the current code, a certificate only when all equal.

The store is made here at a made-up older code version (``OLD``) by the same run function the
engine calls (:func:`~hpea_analysis.study.run.run_one`), so the rows are the current code's rows
and a rerun must find them equal; one tampered row (its RMSE moved by one ulp) must be found by
a rerun of every run, and is missed by a sample that does not draw it, which is the
certificate's stated assumption. Reruns go to a real two-worker Dask cluster on loopback.
"""

from __future__ import annotations

import json
import math
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from hpea_analysis._sources import behaves_as, equivalence_entries
from hpea_analysis.study.plan import source_version
from hpea_analysis.study.planning import fast_plan
from hpea_analysis.study.recertify import (DEFAULT_SAMPLE, compare_rows, recertify, sample_keys,
                                           shipped_studies)
from hpea_analysis.study.run import run_one
from hpea_analysis.study.spec import load_study
from hpea_analysis.study.store import StudyStore

ROOT = Path(__file__).resolve().parents[1]
#: A code version no real source hashes to (16 hex digits, as the real ones).
OLD = "0123456789abcdef"
STUDY_TOML = ('name = "recertify_test"\nseed = 5\nruns = 3\ncontrollers = ["linear", "mpc2"]\n'
              '[scenario]\nbase = "paper"\ntime_scale = 0.1\n'
              '[factors.plant.m_L]\ndist = "uniform"\nlower = 8.0\nupper = 12.0\n')


def _quiet(_m):
    pass


@pytest.fixture(scope="module")
def old_study(tmp_path_factory):
    """``(STUDY.toml, folder)``: a study whose 6 rows are stored under code version OLD."""
    root = tmp_path_factory.mktemp("recertify")
    spec_path = root / "recertify_test.toml"
    spec_path.write_text(STUDY_TOML, encoding="utf-8")
    folder = root / "recertify_test"
    spec = load_study(spec_path)
    with StudyStore(folder) as store:
        store.set_meta("study", spec.to_dict())
        store.set_meta("code_version", OLD)
        for ri in fast_plan(spec, version=OLD):
            assert store.put(run_one(ri), OLD)
        assert store.count() == 6
    return spec_path, folder


def test_equal_rows_are_certified_and_the_version_follows(old_study, cluster, tmp_path):
    registry = tmp_path / "code_equivalence.toml"
    res = recertify([old_study], sample=1, scheduler=cluster.scheduler_address, registry=registry,
                    log=_quiet)
    # one run per controller (sample 1), both equal to the stored rows of OLD
    assert (res.compared, res.different, res.certified, res.written) == (2, 0, True, True)
    assert [(c.controller, c.stored, c.equal) for c in res.comparisons] == [("linear", 3, 1), ("mpc2", 3, 1)]
    (entry,) = equivalence_entries(registry)
    assert (entry["source"], entry["behaves_as"], entry["runs_compared"]) == (source_version(), OLD, 2)
    assert behaves_as(source_version(), registry) == OLD
    again = recertify([old_study], sample=1, registry=registry, log=_quiet)  # no cluster needed
    assert again.already and again.certified and again.compared == 0


def test_a_changed_row_is_found_by_all_runs_and_missed_by_a_sample(old_study, cluster, tmp_path):
    spec_path, folder = old_study
    tampered = tmp_path / "tampered"
    shutil.copytree(folder, tampered)
    with sqlite3.connect(tampered / "study.sqlite") as con:
        keys = [k for (k,) in con.execute("SELECT key FROM runs WHERE controller = 'mpc2'")]
        victim = sample_keys(keys, None)[-1]  # the last one a sample draws: never in a sample of 1
        (row_json,) = con.execute("SELECT row_json FROM runs WHERE key = ?", (victim,)).fetchone()
        row = json.loads(row_json)
        row["rmse_mm"] = math.nextafter(row["rmse_mm"], math.inf)
        con.execute("UPDATE runs SET row_json = ? WHERE key = ?", (json.dumps(row), victim))
    study = [(spec_path, tampered)]
    registry = tmp_path / "code_equivalence.toml"
    sampled = recertify(study, sample=1, scheduler=cluster.scheduler_address, registry=registry,
                        write=False, log=_quiet)
    assert sampled.certified and not sampled.written  # the assumption: the sample did not draw it
    full = recertify(study, sample=None, scheduler=cluster.scheduler_address, registry=registry,
                     log=_quiet)
    assert (full.compared, full.different, full.certified, full.written) == (6, 1, False, False)
    (diff,) = [d for c in full.comparisons for d in c.differences]
    assert diff[0] == victim and diff[1] == "rmse_mm" and diff[2] == math.nextafter(diff[3], math.inf)
    assert not registry.exists()  # nothing recorded


def test_nothing_to_compare_certifies_nothing(old_study, tmp_path):
    # the store's rows are of OLD; asked to compare with another version, every study is skipped
    registry = tmp_path / "code_equivalence.toml"
    res = recertify([old_study], sample=1, as_version="fedcba9876543210", registry=registry, log=_quiet)
    assert (res.compared, res.certified, res.written) == (0, False, False)
    assert res.skipped == [(str(old_study[1]), "no stored run of this plan at code version fedcba9876543210")]
    assert not registry.exists()


def test_compare_rows_as_stored():
    nan_row = {"rmse_mm": math.nan, "seg": {"a": 1.0}, "error": "ValueError: x | Traceback line 12"}
    stored = json.loads(json.dumps({"rmse_mm": None, "rmse_mm_reason": "not a number", "seg": {"a": 1.0},
                                    "error": "ValueError: x | Traceback line 40"}))
    assert compare_rows(stored, nan_row) == []  # NaN as the store keeps it; traceback lines move
    assert compare_rows({"seg": {"a": 1.0}}, {"seg": {"a": 2.0}}) == [("seg.a", 1.0, 2.0)]
    assert compare_rows({"n": 1}, {}) == [("n", 1, "<missing>")]


def test_sample_keys_are_a_stable_subset():
    keys = [f"k{i}" for i in range(20)]
    a = sample_keys(keys, 3)
    assert len(a) == 3 and a == sample_keys(list(reversed(keys)), 3)  # order of the input is irrelevant
    assert sample_keys(keys, 3, seed=1) != a and sorted(sample_keys(keys, None)) == sorted(keys)


def test_behaves_as_follows_a_chain_and_refuses_a_loop(tmp_path):
    reg = tmp_path / "eq.toml"
    reg.write_text('[[equivalent]]\nsource = "c"\nbehaves_as = "b"\n'
                   '[[equivalent]]\nsource = "b"\nbehaves_as = "a"\n', encoding="utf-8")
    assert (behaves_as("c", reg), behaves_as("b", reg), behaves_as("x", reg)) == ("a", "a", "x")
    assert behaves_as("x", tmp_path / "missing.toml") == "x"
    reg.write_text('[[equivalent]]\nsource = "a"\nbehaves_as = "b"\n'
                   '[[equivalent]]\nsource = "b"\nbehaves_as = "a"\n', encoding="utf-8")
    with pytest.raises(ValueError, match="loop"):
        behaves_as("a", reg)


def test_shipped_studies_are_found():
    found = {s.name: f.name for s, f in shipped_studies(ROOT / "studies")}
    # make study's folders (Makefile) that hold a store; tunings and falsifications are not studies
    assert {"small.toml", "matching_set.toml", "limit_check.toml", "monte_carlo.toml"} <= set(found)
    assert "tune_equal.toml" not in found and "falsify.toml" not in found


def _hpea(*args):
    return subprocess.run([sys.executable, "-m", "hpea_analysis.cli", "recertify", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_cli_bad_input_is_one_line(tmp_path):
    p = _hpea(str(tmp_path / "nosuch.toml"))
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0 and "no such study file" in p.stderr
    p = _hpea("studies/small.toml", "--sample", "0")
    assert p.returncode == 2 and "--sample 0" in p.stderr


def test_cli_default_sample_is_the_modules():
    from hpea_analysis.cli import build_parser

    assert build_parser().parse_args(["recertify"]).sample == DEFAULT_SAMPLE


def test_one_hash_layout_for_the_package_hashes(tmp_path):
    """source_hash, the report's code hash and the warm report's key share
    _sources.hash_files's layout: each file's relative path, then its bytes, in sorted order
    (the layout the certified study versions were made with, so it is pinned here by hand)."""
    import hashlib

    from hpea_analysis._sources import PACKAGE, source_hash
    from hpea_analysis.report.sections.reproducibility import code_hash

    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_bytes(b"A = 1\n")
    (tmp_path / "sub" / "b.py").write_bytes(b"B = 2\n")
    (tmp_path / "notes.txt").write_bytes(b"not a source\n")
    by_hand = hashlib.sha256(b"a.py" + b"A = 1\n" + b"sub/b.py" + b"B = 2\n").hexdigest()[:16]
    assert source_hash(["."], tmp_path) == by_hand
    assert source_hash(["sub", "a.py", "missing.py"], tmp_path) == hashlib.sha256(
        b"sub/b.py" + b"B = 2\n" + b"a.py" + b"A = 1\n").hexdigest()[:16]
    # the report's code hash is the source hash of the whole installed package
    assert code_hash() == source_hash(["."], PACKAGE)
