"""The bottom modules shared by verification and the report: figure format and named
tolerances (issue 9: one of each). The JSON cleaner is tested in ``test_strict_json.py``."""

from __future__ import annotations

import math

import numpy as np

from hpea_analysis import tolerances as T
from hpea_analysis.formatting import fmt_figure


def test_fmt_figure_as_the_tables_print_it():
    # expected strings written by hand from the format: 4 significant digits in [1e-3, 1e6)
    assert fmt_figure(0.0) == "0"
    assert fmt_figure(1.23456) == "1.235"
    assert fmt_figure(np.float64(5.275e9)) == "5.275e+09"
    assert fmt_figure(2.0e-4) == "2.000e-04"
    assert fmt_figure(math.nan) == "nan" and fmt_figure(-math.inf) == "-inf"
    assert fmt_figure(True) == "True" and fmt_figure(None) == "None" and fmt_figure(3) == "3"
    assert fmt_figure([0.5, (1e7, "x")]) == "[0.5, [1.000e+07, x]]"


def test_tolerances_are_the_printed_thresholds():
    # VERIFICATION.md V1, V2, V6-V9, V11
    assert (T.HESSIAN_COND_MAX, T.LAW_TOL, T.KKT_TOL, T.BOUND_TOL, T.RATE_TOL, T.SLACK_TOL, T.JAC_RTOL) == (
        1e10, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-5)


def test_one_number_format_with_a_text_for_missing_figures():
    # hpea bench's tables print what the report prints, and "n/a" for a figure not measured
    from hpea_analysis.bench.tables import fmt_figure as bench_figure

    for v in (1.23456, 5.275e9, 2.0e-4, 0.0, 3):
        assert bench_figure(v) == fmt_figure(v)
    assert bench_figure(None) == bench_figure(math.nan) == bench_figure(np.float64(math.inf)) == "n/a"
    assert bench_figure("skipped") == "skipped"
    assert fmt_figure([None, math.nan, 1.0], missing="-") == "[-, -, 1]"
    assert fmt_figure(None) == "None"  # without missing, as before
