"""Imports go only downward (issue 9): the import-linter layers contract of pyproject.toml.

The contract lists the package's layers from the command line down to the bottom modules; a
module importing a layer above its own breaks it, and this test fails with import-linter's
report of the offending import. A second test shows the check is live: the same tool, given a
contract with two layers swapped, must find the real imports that break it.
"""

from __future__ import annotations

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
    assert "1 kept, 0 broken" in proc.stdout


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
