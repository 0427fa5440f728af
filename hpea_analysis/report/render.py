"""`make report`: one reproducible report (HTML, Markdown, PNG figures, JSON).

A report is a list of :class:`~hpea_analysis.report.blocks.Section` objects, each produced by a
*builder* ``build(ctx: ReportContext) -> Section`` in :mod:`hpea_analysis.report.sections`.
Builders render data computed below the report (verdicts included); only :func:`write_report`
writes files. Sections are made of blocks (:mod:`hpea_analysis.report.blocks`) that render to
both Markdown and self-contained HTML.

Determinism: every JSON file is written with sorted keys; figures that depend on wall-clock
timing are kept in ``timings.json`` and in fields whose names end in ``_ms``/``_us``, so two
runs give byte-identical JSON elsewhere (V24).
"""

from __future__ import annotations

import base64
import html
import importlib
import io
import json
import math
import re
import time
from pathlib import Path

import numpy as np

from hpea_analysis.files import AtomicGroup, canonical_json, write_json
from hpea_analysis.formatting import fmt_figure
from hpea_analysis.report.blocks import Bullets, Code, Figure, Math, Section, Table, Text
from hpea_analysis.report.context import ReportContext

__all__ = ["SECTION_BUILDERS", "BUILD_LAST", "TIMING_KEY", "build_report", "write_report", "dump_json",
           "strip_timing", "render_markdown", "render_html"]


#: (section key, "module:function") in reading order (issue 6). The summary is shown first.
SECTION_BUILDERS: list[tuple[str, str]] = [
    ("parameters", "hpea_analysis.report.sections.model:parameters_section"),
    ("modelling", "hpea_analysis.report.sections.model:modelling_section"),
    ("derivation", "hpea_analysis.report.sections.model:derivation_section"),
    ("plant_checks", "hpea_analysis.report.sections.model:plant_checks_section"),
    ("audit", "hpea_analysis.report.sections.audit:audit_section"),
    ("accuracy", "hpea_analysis.report.sections.accuracy:accuracy_section"),
    ("loops", "hpea_analysis.report.sections.loops:loops_section"),
    ("mpc_design", "hpea_analysis.report.sections.mpc_design:mpc_design_section"),
    ("identified", "hpea_analysis.report.sections.identified:identified_section"),
    ("table2", "hpea_analysis.report.sections.closed_loop:table2_section"),
    ("physical_limit", "hpea_analysis.report.sections.limits:physical_limit_section"),
    ("figures", "hpea_analysis.report.sections.closed_loop:figures_section"),
    ("sensitivity", "hpea_analysis.report.sections.closed_loop:sensitivity_section"),
    ("study", "hpea_analysis.report.sections.study:study_section"),
    ("tuning", "hpea_analysis.report.sections.tuning:tuning_section"),
    ("verification", "hpea_analysis.report.sections.verification:verification_section"),
    ("performance", "hpea_analysis.report.sections.performance:performance_section"),
    ("reproducibility", "hpea_analysis.report.sections.reproducibility:reproducibility_section"),
    ("environment", "hpea_analysis.report.sections.model:environment_section"),
]
#: Built after all the others, whatever their place in the reading order: the reproducibility
#: check compares the others' JSON with the previous report; the verification table reads
#: every other section's checks; the manifest records the scenarios they ran.
BUILD_LAST: tuple[str, ...] = ("reproducibility", "verification", "environment")

#: Keys of fields holding wall-clock measurements; every other JSON field is deterministic (V24).
TIMING_KEY = re.compile(r"(_ms|_us|wall_s|_per_s|realtime_factor|_time_s|_overruns)(_reason)?$")
SUMMARY_BUILDER = "hpea_analysis.report.sections.model:summary_section"


def _resolve(spec: str):
    mod, fn = spec.split(":")
    return getattr(importlib.import_module(mod), fn)


def build_report(ctx: ReportContext, builders=None) -> list[Section]:
    """Run every builder and the summary; returns the sections in reading order, summary first.

    Builders run in list order except those in :data:`BUILD_LAST`, which run at the end (in
    their order there). ``ctx.cache["sections"]`` holds the sections built so far.
    """
    builders = list(SECTION_BUILDERS if builders is None else builders)
    order = ([b for b in builders if b[0] not in BUILD_LAST]
             + [b for k in BUILD_LAST for b in builders if b[0] == k])
    built: list[Section] = []
    ctx.cache["sections"] = built
    t_all = time.perf_counter()
    bar = ctx.progress.stage("report", total=len(order))
    try:
        for key, spec in order:
            t0 = time.perf_counter()
            bar.set_postfix_str(key)
            if not ctx.progress.enabled:
                ctx.progress.log(f"[report] {key} ...")
            sec = _resolve(spec)(ctx)
            sec.timings.setdefault("section_wall_s", round(time.perf_counter() - t0, 3))
            built.append(sec)
            bar.update(1)
    finally:
        bar.close()
    by_key = {s.key: s for s in built}
    sections = [by_key[k] for k, _ in builders]
    summary = _resolve(SUMMARY_BUILDER)(ctx, sections)
    summary.timings["report_wall_s"] = round(time.perf_counter() - t_all, 3)
    return [summary] + sections


# ---------------------------------------------------------------------------- V24 helpers

def strip_timing(obj):
    """``obj`` without the wall-clock fields (keys matching :data:`TIMING_KEY`)."""
    if isinstance(obj, dict):
        return {k: strip_timing(v) for k, v in obj.items() if not TIMING_KEY.search(str(k))}
    if isinstance(obj, list):
        return [strip_timing(v) for v in obj]
    return obj


def _as_written(obj):
    """The JSON value ``obj`` becomes in a file (what :func:`dump_json` writes)."""
    return json.loads(canonical_json(obj))


# ---------------------------------------------------------------------------- rendering

def dump_json(obj, path: Path, group: AtomicGroup | None = None):
    """Write strict canonical JSON (:func:`hpea_analysis.files.canonical_json`: sorted keys,
    NaN/inf as ``null`` with a ``KEY_reason`` sibling) for byte-stable output, atomically; with
    ``group``, as a member of that :class:`~hpea_analysis.files.AtomicGroup`."""
    (write_json if group is None else group.write_json)(path, obj)


def _inline_html(s: str) -> str:
    s = html.escape(s)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", s)
    return s


def _md_cell(v) -> str:
    return fmt_figure(v).replace("|", "\\|").replace("\n", " ")


def render_markdown(sections: list[Section]) -> str:
    out = ["# hpea-analysis report: Rouzbeh & Bone (2020) reproduced and verified", ""]
    out.append("Contents: " + ", ".join(f"[{s.title}](#{s.key})" for s in sections))
    out.append("")
    for s in sections:
        out += [f'<a id="{s.key}"></a>', "", f"## {s.title}", ""]
        for b in s.blocks:
            if isinstance(b, Text):
                out += [b.text, ""]
            elif isinstance(b, Bullets):
                out += [f"- {it}" for it in b.items] + [""]
            elif isinstance(b, Code):
                out += ["```", b.text, "```", ""]
            elif isinstance(b, Math):
                out += [f"{b.label}", "", "$$", b.latex, "$$", ""] if b.label else ["$$", b.latex, "$$", ""]
            elif isinstance(b, Table):
                if b.caption:
                    out += [f"*{b.caption}*", ""]
                out.append("| " + " | ".join(b.columns) + " |")
                out.append("|" + "---|" * len(b.columns))
                out += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in b.rows]
                out.append("")
            elif isinstance(b, Figure):
                out += [f"![{b.caption or b.name}]({b.name}.png)", "", f"*{b.caption}*" if b.caption else "", ""]
    return "\n".join(out)


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:1em 0;font-size:.88em}td,th{border:1px solid #ccc;padding:.25em .5em;
text-align:left;vertical-align:top}th{background:#f3f3f3}caption{caption-side:top;text-align:left;font-style:italic}
img{max-width:100%;border:1px solid #eee}pre{background:#f7f7f7;padding:.6em;overflow-x:auto}
.math{background:#fbfbf4;padding:.4em .6em;font-family:monospace;overflow-x:auto;white-space:pre-wrap}
.fail{color:#b00;font-weight:bold}.pass{color:#070}nav a{margin-right:.8em}
"""


def _cell_html(v) -> str:
    s = fmt_figure(v)
    if s in ("PASS", "pass", "True") and isinstance(v, (str, bool)):
        return f'<td class="pass">{html.escape(s)}</td>'
    if s in ("FAIL", "fail", "False") and isinstance(v, (str, bool)):
        return f'<td class="fail">{html.escape(s)}</td>'
    return f"<td>{_inline_html(s)}</td>"


def render_html(sections: list[Section], pngs: dict[str, bytes]) -> str:
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           "<title>hpea-analysis report</title>", f"<style>{_CSS}</style></head><body>",
           "<h1>hpea-analysis report: Rouzbeh &amp; Bone (2020) reproduced and verified</h1>",
           "<nav>" + "".join(f'<a href="#{s.key}">{html.escape(s.title)}</a>' for s in sections) + "</nav>"]
    for s in sections:
        out.append(f'<section id="{s.key}"><h2>{html.escape(s.title)}</h2>')
        for b in s.blocks:
            if isinstance(b, Text):
                out.append(f"<p>{_inline_html(b.text)}</p>")
            elif isinstance(b, Bullets):
                out.append("<ul>" + "".join(f"<li>{_inline_html(i)}</li>" for i in b.items) + "</ul>")
            elif isinstance(b, Code):
                out.append(f"<pre>{html.escape(b.text)}</pre>")
            elif isinstance(b, Math):
                lab = f"<strong>{html.escape(b.label)}</strong> " if b.label else ""
                if b.mathml:
                    # HTML5 parses <math> as MathML without a namespace declaration
                    out.append(f'<div class="math">{lab}<math display="block">{b.mathml}</math></div>')
                else:
                    out.append(f'<div class="math">{lab}\\[{html.escape(b.latex)}\\]</div>')
            elif isinstance(b, Table):
                cap = f"<caption>{_inline_html(b.caption)}</caption>" if b.caption else ""
                head = "".join(f"<th>{_inline_html(c)}</th>" for c in b.columns)
                body = "".join("<tr>" + "".join(_cell_html(c) for c in r) + "</tr>" for r in b.rows)
                out.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            elif isinstance(b, Figure):
                data = base64.b64encode(pngs[b.name]).decode("ascii")
                out.append(f'<figure><img alt="{html.escape(b.caption or b.name)}" '
                           f'src="data:image/png;base64,{data}"><figcaption>{_inline_html(b.caption)}'
                           f"</figcaption></figure>")
        out.append("</section>")
    out.append("</body></html>")
    return "\n".join(out)


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    # metadata=None entries drop the Software/date stamps so PNGs are byte-stable
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def write_report(sections: list[Section], out_dir: Path) -> Path:
    """Write index.html, report.md, PNGs and JSON files into ``out_dir``; returns index path.

    The files are one :class:`~hpea_analysis.files.AtomicGroup`: all are rendered and staged
    in temporary files first and renamed into place together, so a failed or interrupted
    write leaves the previous report as it was (V28).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pngs = {}
    for s in sections:
        for b in s.blocks:
            if isinstance(b, Figure):
                if b.name in pngs:
                    raise ValueError(f"duplicate figure name {b.name!r}")
                pngs[b.name] = _png(b.fig)
    results, timings, checks = {}, {}, []
    index = out_dir / "index.html"
    with AtomicGroup() as group:
        for s in sections:
            for name, obj in s.json_files.items():
                dump_json(obj, out_dir / name, group)
            if s.results:
                results[s.key] = s.results
            if s.timings:
                timings[s.key] = s.timings
            checks += list(s.checks)
        for name, data in pngs.items():
            group.write_bytes(out_dir / f"{name}.png", data)
        dump_json(results, out_dir / "results.json", group)
        dump_json(timings, out_dir / "timings.json", group)
        group.write_text(out_dir / "report.md", render_markdown(sections))
        group.write_text(index, render_html(sections, pngs))
    return index
