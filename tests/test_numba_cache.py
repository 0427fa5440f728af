"""The package keeps numba's on-disk cache in step with the kernels' source (hpea_analysis._numba_cache).

Numba keys a cached kernel on its own file only: a change in a module it calls (the generated
plant kernels of model/_generated.py, compiled into model/plant.py) was invisible, and a warm
checkout ran the old machine code (MPC1's golden run passed on a warm cache and failed on a
fresh clone, 2026-12-15).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hpea_analysis import _numba_cache as NC

ROOT = Path(__file__).resolve().parents[1]
#: The last position of a 50-step open-loop run from rest with valves 1 and 4 open (printed with repr).
SCRIPT = ("import numpy as np\n"
          "from hpea_analysis.model.plant import Plant, equilibrium_state\n"
          "from hpea_analysis.params import TABLE1\n"
          "X = Plant(TABLE1).run(equilibrium_state(TABLE1), np.tile([1.0, 0, 0, 1.0, 0.0], (50, 1)))\n"
          "print(repr(float(X[-1, 0])))\n")


def _position(pkg_root: Path, env_extra=None) -> float:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(pkg_root), **(env_extra or {}))
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=pkg_root, env=env, check=True,
                         capture_output=True, text=True, timeout=600)
    return float(out.stdout.strip())


@pytest.mark.slow
def test_a_change_in_a_called_module_reaches_a_warm_cache(tmp_path):
    """A copy of the package: run (cache filled), double chamber A's term of the generated
    pneumatic force (3) in _generated.py (a module the cached kernel calls, not the kernel's own
    file), run again: the result moves, and equals a run on an empty cache (the new code)."""
    pkg = tmp_path / "pkg"
    shutil.copytree(ROOT / "hpea_analysis", pkg / "hpea_analysis",
                    ignore=shutil.ignore_patterns("__pycache__"))
    before = _position(pkg)
    assert any((pkg / "hpea_analysis" / "model" / "__pycache__").glob("plant.*.nbi"))
    gen = pkg / "hpea_analysis" / "model" / "_generated.py"
    text = gen.read_text(encoding="utf-8")
    old = "    return p[4]*(w[ix, 2] + t0) - p[5]*(w[ix, 3] + t0)\n"
    assert text.count(old) == 1, "the generated pneumatic_force_row changed form: update this test"
    gen.write_text(text.replace(old, "    return 2.0*p[4]*(w[ix, 2] + t0) - p[5]*(w[ix, 3] + t0)\n"),
                   encoding="utf-8")
    after = _position(pkg)
    fresh = _position(pkg, {"NUMBA_CACHE_DIR": str(tmp_path / "empty_cache")})
    assert after != before
    assert after == fresh


def test_refresh_removes_kernels_only_when_the_source_changed(tmp_path):
    """A fake package tree: cached kernels of a stale stamp are removed and the stamp written;
    with the current stamp nothing is removed; NUMBA_CACHE_DIR's mirror folders are found."""
    pkg = tmp_path / "hpea_analysis"
    for rel in ("model", "control", "sim", "analysis"):
        (pkg / rel).mkdir(parents=True)
        (pkg / rel / "m.py").write_text("x = 1\n", encoding="utf-8")
    (pkg / "analysis" / "metrics.py").write_text("y = 2\n", encoding="utf-8")
    cache = pkg / "model" / "__pycache__"
    cache.mkdir()
    for name in ("plant._step-80.py311.nbi", "plant._step-80.py311.1.nbc", "plant.cpython-311.pyc"):
        (cache / name).write_bytes(b"x")
    (cache / NC.STAMP_NAME).write_text("stale\n", encoding="ascii")
    assert NC.refresh(pkg, cache_root="") == 2  # the .nbi and the .nbc; the .pyc stays
    assert sorted(p.name for p in cache.iterdir()) == [NC.STAMP_NAME, "plant.cpython-311.pyc"]
    assert (cache / NC.STAMP_NAME).read_text(encoding="ascii").strip() == NC.source_hash(pkg)
    (cache / "plant._step-80.py311.nbi").write_bytes(b"x")
    assert NC.refresh(pkg, cache_root="") == 0  # same source: kept
    (pkg / "sim" / "m.py").write_text("x = 2\n", encoding="utf-8")
    assert NC.refresh(pkg, cache_root="") == 1  # a source changed
    mirrors = NC.cache_dirs(pkg, str(tmp_path / "nc"))
    assert tmp_path / "nc" / (pkg / "model").relative_to("/") in mirrors and len(mirrors) == 4
