"""The blocks a report section is made of; each renders to Markdown and to HTML
(:mod:`hpea_analysis.report.render`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["Text", "Table", "Figure", "Math", "Bullets", "Code", "Section"]


@dataclass
class Text:
    """A paragraph; inline ``code`` and **bold** are rendered."""

    text: str


@dataclass
class Bullets:
    items: list[str]


@dataclass
class Code:
    text: str


@dataclass
class Math:
    """A displayed equation: LaTeX source for Markdown viewers and presentation MathML for the
    HTML page (browsers render MathML natively; without ``mathml`` the HTML shows the LaTeX
    source)."""

    latex: str
    label: str = ""
    mathml: str = ""


@dataclass
class Table:
    """A table; ``anchor`` (optional) is its id in the HTML page, a target for links."""

    columns: list[str]
    rows: list[list[Any]]
    caption: str = ""
    anchor: str = ""


@dataclass
class Figure:
    """A matplotlib figure written as ``<name>.png`` and embedded in the HTML, with the caption
    its section supplies: what the figure shows and what to look at in it (required: a figure
    without one leaves the reader to guess)."""

    name: str
    fig: Any
    caption: str

    def __post_init__(self):
        if not str(self.caption).strip():
            raise ValueError(f"figure {self.name!r} needs a caption saying what to look at")
        # out of pyplot's registry as soon as it is a block: a report holds more figures than
        # pyplot keeps open without a warning (20), and until written nothing else needs them
        # there; the figure itself still renders (savefig) as before
        if hasattr(self.fig, "savefig"):
            import matplotlib.pyplot as plt

            plt.close(self.fig)


@dataclass
class Section:
    """One report section.

    ``json_files`` are written as ``reports/<name>``; ``results`` are gathered into
    ``results.json`` under the section key; ``timings`` into ``timings.json``.
    """

    key: str
    title: str
    blocks: list = field(default_factory=list)
    json_files: dict[str, Any] = field(default_factory=dict)
    results: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, Any] = field(default_factory=dict)
    checks: list = field(default_factory=list)  # CheckResult records for the verification table
