"""The warm report (``hpea_analysis.report.cache``): the last report's sections are reused only
when every input is unchanged, the reuse is said in the report, and anything else recomputes.

A stand-in ``build`` (two small sections, one figure) keeps these tests to a second; the real
builders are exercised by the report tests, which call ``build_report`` directly (no cache).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

from hpea_analysis.report.blocks import Figure, Section, Text  # noqa: E402
from hpea_analysis.report.cache import CACHE_DIR, cached_report, report_key  # noqa: E402
from hpea_analysis.report.context import ReportContext  # noqa: E402
from hpea_analysis.report.render import write_report  # noqa: E402


class Builder:
    """Counts its calls; each call makes fresh sections (a figure with one line)."""

    def __init__(self):
        self.calls = 0

    def __call__(self, ctx):
        self.calls += 1
        fig, ax = plt.subplots(figsize=(2, 1.5))
        ax.plot([0, 1, 2], [0, 1, 0])
        return [Section("summary", "Summary", blocks=[Text("the answer")]),
                Section("body", "Body", blocks=[Figure("tri", fig, caption="look at the peak")],
                        results={"x": 1.5})]


def _folders(tmp_path):
    inp = tmp_path / "inputs"
    inp.mkdir(exist_ok=True)
    (inp / "study.csv").write_text("a,b\n1,2\n", encoding="utf-8")
    return [inp]


def test_second_report_reuses_and_says_so(tmp_path):
    ctx, out, folders, build, lines = ReportContext(quick=True), tmp_path / "rep", _folders(tmp_path), Builder(), []
    first, reused = cached_report(ctx, out, build, folders=folders, log=lines.append)
    assert not reused and build.calls == 1
    png = first[1].blocks[0].fig
    assert isinstance(png, bytes) and png.startswith(b"\x89PNG")  # rendered once, kept as bytes
    assert len(list((out / CACHE_DIR).glob("report-*.pkl"))) == 1
    second, reused = cached_report(ctx, out, build, folders=folders, log=lines.append)
    assert reused and build.calls == 1  # nothing rebuilt
    assert "reuses the sections computed at" in second[0].blocks[0].text
    assert second[0].blocks[1].text == "the answer" and second[1].results == {"x": 1.5}
    assert second[1].blocks[0].fig == png
    assert second[0].timings["report_cache"]["reused"] is True
    assert any("reusing the sections computed at" in m for m in lines)
    # the files written from the reused sections hold the same figure, byte for byte
    write_report(second, out)
    assert (out / "tri.png").read_bytes() == png


def test_any_changed_input_recomputes(tmp_path):
    ctx, out, folders, build = ReportContext(quick=True), tmp_path / "rep", _folders(tmp_path), Builder()
    cached_report(ctx, out, build, folders=folders, log=lambda m: None)
    key = report_key(ctx, folders)
    # a study file's bytes
    (folders[0] / "study.csv").write_text("a,b\n1,3\n", encoding="utf-8")
    assert report_key(ctx, folders) != key
    _, reused = cached_report(ctx, out, build, folders=folders, log=lambda m: None)
    assert not reused and build.calls == 2
    assert len(list((out / CACHE_DIR).glob("report-*.pkl"))) == 1  # only the current one kept
    # the report's own inputs: quick, the plant
    assert report_key(ReportContext(quick=False), folders) != report_key(ctx, folders)
    from hpea_analysis.params import TABLE1

    assert report_key(ReportContext(quick=True, params=TABLE1.replace(m_L=11.0)), folders) != report_key(ctx, folders)
    # another set of sections (a caller's own builders)
    assert report_key(ctx, folders, variant="subset") != report_key(ctx, folders)
    # a new file in an input folder
    k = report_key(ctx, folders)
    (folders[0] / "extra.toml").write_text("x = 1\n", encoding="utf-8")
    assert report_key(ctx, folders) != k


def test_no_cache_and_a_damaged_cache_recompute(tmp_path):
    ctx, out, folders, build, lines = ReportContext(quick=True), tmp_path / "rep", _folders(tmp_path), Builder(), []
    cached_report(ctx, out, build, folders=folders, log=lines.append)
    _, reused = cached_report(ctx, out, build, use_cache=False, folders=folders, log=lines.append)
    assert not reused and build.calls == 2
    (path,) = (out / CACHE_DIR).glob("report-*.pkl")
    path.write_bytes(b"not a pickle")
    sections, reused = cached_report(ctx, out, build, folders=folders, log=lines.append)
    assert not reused and build.calls == 3 and sections[0].blocks[0].text == "the answer"
    assert any("cannot be used" in m and "recomputing" in m for m in lines)
    # and the recomputed report was kept again
    assert cached_report(ctx, out, build, folders=folders, log=lines.append)[1]
