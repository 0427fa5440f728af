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


#: (section key, "module:function") in reading order. The summary is shown first.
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
    ("sensitivity_paper", "hpea_analysis.report.sections.closed_loop:paper_sensitivity_section"),
    ("study", "hpea_analysis.report.sections.study:study_section"),
    ("tuning", "hpea_analysis.report.sections.tuning:tuning_section"),
    ("requirements", "hpea_analysis.report.sections.requirements:requirements_section"),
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
    ctx.sections = tuple(k for k, _ in builders)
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
    """Inline Markdown as HTML: ``code``, **bold** and links to the page's own anchors
    ``[text](#id)`` (nothing outside the page: it stays self-contained)."""
    s = html.escape(s)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", s)
    s = re.sub(r"\[([^\]]+)\]\(#([A-Za-z0-9_-]+)\)", r'<a href="#\2">\1</a>', s)
    return s


def _md_cell(v) -> str:
    return fmt_figure(v).replace("|", "\\|").replace("\n", " ")


def render_markdown(sections: list[Section]) -> str:
    out = ["# hpea-analysis report: Rouzbeh & Bone (2020) reproduced and verified", "", "Contents:", ""]
    out += [f"- [{s.title}](#{s.key})" for s in sections]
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
                if b.anchor:
                    out += [f'<a id="{b.anchor}"></a>', ""]
                if b.caption:
                    out += [f"*{b.caption}*", ""]
                out.append("| " + " | ".join(b.columns) + " |")
                out.append("|" + "---|" * len(b.columns))
                out += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in b.rows]
                out.append("")
            elif isinstance(b, Figure):
                out += [f"![{b.caption}]({b.name}.png)", "", f"*{b.caption}*", ""]
    return "\n".join(out)


#: The page's style: a contents sidebar fixed at the left (a bar at the top on a narrow screen),
#: the first section open and every other one a collapsed <details>, a compact first screen.
_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0;color:#222;line-height:1.4}
main{margin-left:215px;max-width:1100px;padding:0 1.2em 3em}
nav.toc{position:fixed;top:0;left:0;bottom:0;width:195px;overflow-y:auto;background:#f6f6f6;
border-right:1px solid #ddd;padding:.6em .5em;font-size:.8em;line-height:1.3;box-sizing:border-box}
nav.toc ol{margin:.3em 0;padding-left:1.4em}nav.toc li{margin:.2em 0}nav.toc a{color:#124;text-decoration:none}
nav.toc a:hover{text-decoration:underline}nav.toc button{font-size:.95em;margin:.3em .2em 0 0}
@media (max-width:900px){main{margin-left:0}nav.toc{position:sticky;bottom:auto;width:auto;max-height:30vh;
border-right:0;border-bottom:1px solid #ddd;z-index:1}nav.toc ol{columns:2}}
h1{font-size:1.25em;margin:.5em 0 .2em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.15em;
margin:1em 0 .4em}
section.first h2{margin-top:.3em}section.first>p{margin:.3em 0;font-size:.92em}
details.sec{margin:.3em 0}details.sec>summary{cursor:pointer;list-style-position:outside;margin-left:1em}
details.sec>summary h2{display:inline-block;margin:.5em 0 .2em;border:0}details.sec[open]>summary h2{border:0}
details.sec>summary::marker{color:#777}
table{border-collapse:collapse;margin:.6em 0;font-size:.85em}td,th{border:1px solid #ccc;padding:.2em .45em;
text-align:left;vertical-align:top}th{background:#f3f3f3}caption{caption-side:top;text-align:left;font-style:italic}
table#claims{font-size:.8em;line-height:1.25}#claims td,#claims th{padding:.15em .4em}
figure{margin:1em 0}img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.9em;color:#333;background:#f8f8f0;border-left:3px solid #cc9;padding:.3em .6em;margin-top:.2em}
pre{background:#f7f7f7;padding:.6em;overflow-x:auto}
.math{background:#fbfbf4;padding:.4em .6em;font-family:monospace;overflow-x:auto;white-space:pre-wrap}
.fail{color:#b00;font-weight:bold}.pass{color:#070}
@media print{nav.toc{display:none}main{margin-left:0}}
"""

#: Opens the collapsed section a link (or the address's #fragment) points into, and the two
#: buttons of the contents; plain DOM, no library (the page stays self-contained).
_SCRIPT = """
function hpeaOpen(id){var e=document.getElementById(id);while(e){if(e.tagName==='DETAILS'){e.open=true;}
e=e.parentElement;}}
function hpeaOpenHash(){if(location.hash.length>1){hpeaOpen(decodeURIComponent(location.hash.slice(1)));}}
window.addEventListener('hashchange',hpeaOpenHash);hpeaOpenHash();
document.addEventListener('click',function(ev){var a=ev.target.closest('a[href^="#"]');
if(a){hpeaOpen(decodeURIComponent(a.getAttribute('href').slice(1)));}});
function hpeaAll(open){document.querySelectorAll('details.sec').forEach(function(d){d.open=open;});}
"""


def _cell_html(v) -> str:
    s = fmt_figure(v)
    if s in ("PASS", "pass", "True") and isinstance(v, (str, bool)):
        return f'<td class="pass">{html.escape(s)}</td>'
    if s in ("FAIL", "fail", "False") and isinstance(v, (str, bool)):
        return f'<td class="fail">{html.escape(s)}</td>'
    return f"<td>{_inline_html(s)}</td>"


def _blocks_html(blocks, pngs: dict[str, bytes]) -> list[str]:
    out = []
    for b in blocks:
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
            attrs = f' id="{html.escape(b.anchor)}"' if b.anchor else ""
            out.append(f"<table{attrs}>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif isinstance(b, Figure):
            data = base64.b64encode(pngs[b.name]).decode("ascii")
            out.append(f'<figure id="fig-{html.escape(b.name)}"><img alt="{html.escape(b.caption)}" '
                       f'src="data:image/png;base64,{data}"><figcaption>{_inline_html(b.caption)}'
                       f"</figcaption></figure>")
    return out


def render_html(sections: list[Section], pngs: dict[str, bytes]) -> str:
    """The self-contained page: a contents sidebar that stays in view, the first section (the
    summary) open, every other section a collapsed ``<details>`` that a contents link opens."""
    toc = "".join(f'<li><a href="#{s.key}">{html.escape(s.title)}</a></li>' for s in sections)
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           '<meta name="viewport" content="width=device-width, initial-scale=1">',
           "<title>hpea-analysis report</title>", f"<style>{_CSS}</style></head><body>",
           f'<nav class="toc" aria-label="Contents"><strong>Contents</strong><ol>{toc}</ol>'
           '<button type="button" onclick="hpeaAll(true)">open all</button>'
           '<button type="button" onclick="hpeaAll(false)">close all</button></nav>',
           "<main>",
           "<h1>hpea-analysis report: Rouzbeh &amp; Bone (2020) reproduced and verified</h1>"]
    for i, s in enumerate(sections):
        if i == 0:
            out.append(f'<section id="{s.key}" class="first"><h2>{html.escape(s.title)}</h2>')
            out += _blocks_html(s.blocks, pngs)
            out.append("</section>")
        else:
            out.append(f'<details id="{s.key}" class="sec"><summary><h2>{html.escape(s.title)}</h2></summary>')
            out += _blocks_html(s.blocks, pngs)
            out.append("</details>")
    out += ["</main>", f"<script>{_SCRIPT}</script>", "</body></html>"]
    return "\n".join(out)


def _png(fig) -> bytes:
    """The PNG of a matplotlib figure (closed afterwards); bytes are already one (a reused report)."""
    import matplotlib.pyplot as plt

    if isinstance(fig, bytes):
        return fig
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
