"""The public face: ``hpea_analysis``'s names resolve lazily and run a closed loop; sections stand alone.

``import hpea_analysis`` loads the parameter names only (the CLI's ``--version`` stays fast); every
other public name is imported on first access. A short closed loop through those names alone
gives a result whose :meth:`~hpea_analysis.sim.result.ClosedLoopResult.to_pandas` holds its
samples exactly. No report section imports another one: what they share lives in
:mod:`hpea_analysis.report.folders` (and the report's other non-section modules).
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import hpea_analysis as hpea

SECTIONS = Path(hpea.__file__).resolve().parent / "report" / "sections"
SECTIONS_PACKAGE = "hpea_analysis.report.sections"
#: Packages that take seconds to import; the bare package import needs none of them.
HEAVY = ("scipy", "numba", "control", "matplotlib", "distributed")
#: What the closed loop needs (its kernels and the plant's physics) once ``simulate`` is touched.
LOOP_NEEDS = ("numpy", "scipy", "numba")
#: Section -> section imports not yet moved below the sections (each pair: importer, imported).
#: The test fails on any other; remove a pair when its import is gone.
PENDING_SECTION_IMPORTS = {("identified", "study"), ("model", "identified"), ("model", "reproducibility")}


def _loaded_after(code: str) -> list[str]:
    """The HEAVY and LOOP_NEEDS packages in ``sys.modules`` after ``code`` in a fresh interpreter."""
    probe = textwrap.dedent(code) + textwrap.dedent(f"""
        import sys
        print(sorted({{m.split('.')[0] for m in sys.modules}} & {set(HEAVY + LOOP_NEEDS)!r}))
    """)
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return ast.literal_eval(proc.stdout.strip().splitlines()[-1])


def test_every_public_name_resolves():
    assert len(set(hpea.__all__)) == len(hpea.__all__)
    for name in hpea.__all__:
        assert getattr(hpea, name) is not None, name
    assert set(hpea.__all__) <= set(dir(hpea))
    assert hpea.simulate.__module__ == "hpea_analysis.sim.loop"
    assert isinstance(hpea.TABLE1, hpea.Params)
    with pytest.raises(AttributeError, match="no_such_name"):
        hpea.no_such_name  # noqa: B018 - the access is the test


def test_import_is_light_and_simulate_loads_the_loop():
    assert _loaded_after("import hpea_analysis") == []
    after = _loaded_after("import hpea_analysis\nhpea_analysis.simulate")
    assert set(LOOP_NEEDS) <= set(after)


def test_closed_loop_through_the_public_names_only():
    # a twentieth of the paper scenario: every segment kind, 1100 plant steps
    result = hpea.simulate(hpea.Plant(hpea.TABLE1), hpea.build("linear", hpea.TABLE1),
                           hpea.paper_scenario().time_scaled(0.05), hpea.SimOptions())
    assert isinstance(result, hpea.ClosedLoopResult) and result.completed
    df = result.to_pandas()
    assert len(df) == result.n_steps == len(result.t)
    assert df.index.name == "t_s"
    np.testing.assert_array_equal(df.index.to_numpy(), result.t)  # a copy, not a recomputation
    np.testing.assert_array_equal(df["x_p_m"].to_numpy(), result.x_p)
    np.testing.assert_array_equal(df[["u_v1", "u_v2", "u_v3", "u_v4"]].to_numpy(), result.u_v)
    ctrl = result.to_pandas("controller")
    assert len(ctrl) == len(result.t_ctrl) and ctrl.index.name == "t_s"
    np.testing.assert_array_equal(ctrl[["applied_F_pd_N", "applied_F_e_N"]].to_numpy(), result.cmd_applied)
    assert list(ctrl["status"]) == list(result.status)
    with pytest.raises(ValueError, match="which"):
        result.to_pandas("pi")


def _section_imports(path: Path) -> set[str]:
    """Section modules ``path`` imports, at module or function level."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the sections package (level 1) or above
                parent = SECTIONS_PACKAGE.rsplit(".", node.level - 1)[0]
                base = f"{parent}.{base}".rstrip(".")
            mods = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        out |= {m.split(".")[3] for m in mods if m.startswith(SECTIONS_PACKAGE + ".")}
    return out


def test_no_section_imports_another_section():
    edges = {(p.stem, imported) for p in SECTIONS.glob("*.py") if p.stem != "__init__"
             for imported in _section_imports(p) if imported != p.stem}
    assert not {("study", "tuning"), ("tuning", "study")} & edges
    assert edges <= PENDING_SECTION_IMPORTS, sorted(edges - PENDING_SECTION_IMPORTS)


def test_section_import_finder_sees_function_level_and_relative_imports(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("def g():\n    from hpea_analysis.report.sections.study import load_summary\n"
                 "from . import tuning\nfrom .. import folders\nimport hpea_analysis.report.sections.audit\n",
                 encoding="utf-8")
    assert _section_imports(f) == {"study", "tuning", "audit"}
