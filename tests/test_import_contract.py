"""Imports go only downward: the import-linter contracts of pyproject.toml.

The contract lists the package's layers from the command line down to the bottom modules; a
module importing a layer above its own breaks it, and this test fails with import-linter's
report of the offending import. A second test shows the check is live: the same tool, given a
contract with two layers swapped, must find the real imports that break it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _lint_imports(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or "lint-imports"
    return subprocess.run([exe, "--no-cache", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_layers_contract_is_kept():
    proc = _lint_imports()
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    # the layers of the package, inside control/ and inside report/, and no cycle anywhere
    assert "4 kept, 0 broken" in proc.stdout


def test_contract_catches_an_import_going_up(tmp_path):
    # model is imported by report (the report renders the plant); declaring model above
    # report must therefore be reported broken, naming a real import
    cfg = tmp_path / "swapped.toml"
    cfg.write_text('[tool.importlinter]\nroot_package = "hpea_analysis"\n\n'
                   '[[tool.importlinter.contracts]]\nname = "swapped"\ntype = "layers"\n'
                   'layers = ["hpea_analysis.model", "hpea_analysis.report"]\n', encoding="utf-8")
    proc = _lint_imports("--config", str(cfg))
    assert proc.returncode != 0
    assert "hpea_analysis.report" in proc.stdout and "BROKEN" in proc.stdout


def test_a_function_level_import_is_seen(tmp_path):
    # control.settings imports model.linear only inside model_for(): a contract that puts the
    # model above the settings must be broken by that import
    cfg = tmp_path / "function_level.toml"
    cfg.write_text('[tool.importlinter]\nroot_package = "hpea_analysis"\n\n'
                   '[[tool.importlinter.contracts]]\nname = "model above settings"\ntype = "layers"\n'
                   'layers = ["hpea_analysis.model", "hpea_analysis.control.settings"]\n', encoding="utf-8")
    top_level = [line for line in (ROOT / "hpea_analysis/control/settings.py").read_text().splitlines()
                 if line.startswith(("import ", "from ")) and "model" in line]
    assert top_level == []  # the premise: no module-level import of the model there
    proc = _lint_imports("--config", str(cfg))
    assert proc.returncode != 0
    assert "hpea_analysis.control.settings -> hpea_analysis.model.linear" in proc.stdout


def test_a_cycle_through_a_function_level_import_is_caught(tmp_path):
    # a package of two modules that import each other, one of them inside a function
    pkg = tmp_path / "cyclic_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("", encoding="utf-8")
    (pkg / "a.py").write_text("import cyclic_pkg.b\n", encoding="utf-8")
    (pkg / "b.py").write_text("def f():\n    from cyclic_pkg import a\n    return a\n", encoding="utf-8")
    cfg = tmp_path / "acyclic.toml"
    cfg.write_text('[tool.importlinter]\nroot_package = "cyclic_pkg"\n\n'
                   '[[tool.importlinter.contracts]]\nname = "no cycles"\ntype = "acyclic_siblings"\n'
                   'ancestors = ["cyclic_pkg"]\n', encoding="utf-8")
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or "lint-imports"
    proc = subprocess.run([exe, "--no-cache", "--config", str(cfg)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(tmp_path)})
    assert proc.returncode != 0 and "BROKEN" in proc.stdout
    assert "No cycles are allowed in cyclic_pkg" in proc.stdout
