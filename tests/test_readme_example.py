"""The README's "As a library" block runs as printed, from one import, and gives a sensible tracking error."""

from __future__ import annotations

import contextlib
import io
import math
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"

#: Band of the printed RMSE [mm]. The block tracks a 20 mm step for 0.5 s after 0.1 s at rest.
#: Lower end: the load cannot follow an instantaneous 20 mm jump, so the first tens of ms alone
#: give an RMSE of a few tenths of a mm or more. Upper end: a loop that never moved would score
#: 20 * sqrt(0.5 / 0.6) = 18.3 mm; 15 mm means it moved most of the way. Measured: 3.8 mm.
RMSE_BAND_MM = (0.5, 15.0)


def library_block() -> str:
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## As a library"):]
    section = section[:section.index("\n## ", 3)]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the section holds one python block"
    return blocks[0]


def test_readme_library_block_runs_and_tracks():
    code = library_block()
    lines = [ln for ln in code.splitlines() if ln.strip()]
    imports = [ln for ln in lines if ln.startswith(("from ", "import "))]
    assert imports == ["import hpea_analysis as hpea"], "one import line, the public face"
    assert len(lines) - len(imports) <= 5
    ns: dict = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), ns)  # noqa: S102 - our own README
    first, *table = out.getvalue().splitlines()
    rmse = float(first)
    assert math.isfinite(rmse) and RMSE_BAND_MM[0] < rmse < RMSE_BAND_MM[1]
    head = "\n".join(table)  # pandas' repr; its width and column elision depend on the console
    assert "x_d_m" in head and "t_s" in head and "0.0020" in head  # five samples from t = 0
    r = ns["result"]
    assert 0.0 <= ns["hpea"].summary(r)["mean_abs_fe_N"] <= r.params.F_e_max
    assert r.completed and r.params.m_L == 12.0 and ns["controller"].horizon == 10
    assert r.counters["bound_violations"] == 0 and r.counters["rate_violations"] == 0
