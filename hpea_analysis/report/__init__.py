"""The report: blocks, context, rendering, provenance and the sections (which render data
computed below the report and decide nothing). Nothing below the report imports it."""

from hpea_analysis.report.blocks import Bullets, Code, Figure, Math, Section, Table, Text
from hpea_analysis.report.context import Progress, ReportContext
from hpea_analysis.report.render import build_report, write_report

__all__ = ["build_report", "write_report", "ReportContext", "Progress",
           "Text", "Table", "Figure", "Math", "Bullets", "Code", "Section"]
