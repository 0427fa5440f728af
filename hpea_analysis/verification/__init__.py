"""The verification matrix (VERIFICATION.md) as code: registry, measurements, table, ``hpea verify``.

* :data:`REGISTRY` holds one :class:`CheckSpec` per VERIFICATION.md row V1..V24: what is checked,
  how, the pass condition as printed (``(*)`` marks our own engineering thresholds), and the
  pytest nodes that back it.
* The ``measure_*`` functions *measure* figures (they return
  :class:`~hpea_analysis.checks.CheckResult` records): the QP and closed-loop constraint
  properties (V6-V10), fault injection (V19), non-finite data (V20), invalid input files (V21),
  and quick versions of rows other modules own (V1, V2, V11, V14-V17, V22, V23) for
  ``hpea verify``. Draws are seeded numpy generators; every figure is a pure function of the
  parameters and the seed.
* :func:`assemble_rows` turns the records of every report section into one row per registry
  entry; a row nobody measured is a failing row with figure ``"not measured"``, never skipped.
* :func:`verification_section` is the report's verification table (built last, from
  ``ctx.cache["sections"]`` plus what this module measures itself) and writes
  ``verification.json``; :func:`cli_verify` is ``hpea verify``.

Timing figures (V18, and the budget-overrun counts of V19 that depend on the machine) are kept
out of the deterministic fields: a timing row's figure is written as ``figure_ms`` (V24).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
import re
import tempfile
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from hpea_analysis.checks import CheckResult
from hpea_analysis.params import TABLE1, HPEAInputError, ParameterError, Params, load_params
from hpea_analysis.control.settings import (LinearPDSettings, MPC2Settings, default_settings_for, load_config,
                                            nominal_model_settings)
from hpea_analysis.report.render import _fmt

__all__ = [
    "CheckSpec", "REGISTRY", "REGISTRY_BY_ID", "NOT_MEASURED", "Row", "assemble_rows", "records",
    "parse_verification_md", "Mutation", "params_to_toml", "parameter_mutations",
    "scenario_mutations", "reference_csv_mutations", "SpySession", "FaultSession", "FAULT_KINDS",
    "measure_hessians", "measure_unconstrained_law", "measure_qp_properties",
    "measure_closed_loop_constraints", "measure_faults", "measure_nonfinite",
    "measure_invalid_inputs", "measure_jacobians", "measure_golden", "measure_plant",
    "MEASURERS", "run_measurers", "quick_checks", "cli_verify", "verification_section",
    "KKT_TOL", "BOUND_TOL", "RATE_TOL", "SLACK_TOL",
]

#: V6 threshold: scaled KKT residual (VERIFICATION.md).
KKT_TOL = 1e-6
#: V7 threshold: QP answer beyond an input bound, in fractions of the input's scale.
BOUND_TOL = 1e-6
#: V8 threshold: applied input change beyond the Delta-u bounds of (19) [N].
RATE_TOL = 1e-6
#: V9 threshold: slack (fraction of the state's range) when the hard QP is feasible.
SLACK_TOL = 1e-6

NOT_MEASURED = "not measured"


# ============================================================================ registry

@dataclass(frozen=True)
class CheckSpec:
    """One row of VERIFICATION.md.

    Parameters
    ----------
    id : str
        ``"V1"`` .. ``"V24"``.
    check, how, threshold : str
        The "Check", "How" and "Pass" columns as printed.
    own_threshold : bool
        The threshold is our engineering choice ((*) in VERIFICATION.md).
    tests : tuple of str
        Pytest nodes (``file::function``) that assert the property.
    measure : str or None
        Key of :data:`MEASURERS` that measures the row in this module (report and ``hpea
        verify``); None when only another report section measures it.
    quick : bool
        ``hpea verify`` runs the row's measurer (a few seconds at most).
    timing : bool
        The figure is a wall-clock measurement (kept out of the deterministic fields).
    sections : tuple of str
        Report sections expected to provide the row's records.
    always : bool
        The report runs ``measure`` even when another section provides records (this module
        owns the row; the records of both decide it). Otherwise ``measure`` is a fallback,
        used only when no section provides the row.
    unmeasured_reason : str
        Why a report run cannot measure the row itself (shown with "not measured").
    """

    id: str
    check: str
    how: str
    threshold: str
    own_threshold: bool
    tests: tuple
    measure: str | None = None
    quick: bool = False
    timing: bool = False
    sections: tuple = ()
    always: bool = False
    unmeasured_reason: str = ""


_T_PROP = "tests/test_properties_mpc.py::"
_T_FAULT = "tests/test_faults.py::"
_T_BAD = "tests/test_bad_data.py::"
_T_VER = "tests/test_verification.py::"

REGISTRY: tuple[CheckSpec, ...] = (
    CheckSpec("V1", "QP well-posed", "eigenvalues of each MPC's condensed Hessian",
              "positive definite, cond < 1e10", False,
              (_T_VER + "test_hessians_positive_definite_and_conditioned",
               "tests/test_mpc.py::test_v1_hessians_positive_definite_and_well_conditioned"),
              measure="hessians", quick=True),
    CheckSpec("V2", "Unconstrained MPC = its linear law",
              "with no active bound, QP solution vs the closed-form gain K = -H^-1 F",
              "max abs diff <= 1e-6 (scaled)", False,
              (_T_PROP + "test_property_unconstrained_qp_equals_linear_law",
               "tests/test_mpc.py::test_v2_unconstrained_qp_equals_closed_form_law",
               "tests/test_mpc.py::test_v2_mpc1_at_the_verification_threshold"),
              measure="unconstrained_law", quick=True),
    CheckSpec("V3", "Nominal stability",
              "eigenvalues of each MPC's unconstrained closed loop on its own model, and on the "
              "linearized full plant", "all inside the unit circle (max abs < 1)", False,
              ("tests/test_analysis.py::test_mpc_unconstrained_loops_stable_on_own_model",),
              measure="section:hpea_analysis.analysis.loops:loops_section", quick=True, sections=("loops",)),
    CheckSpec("V4", "Margins of each loop",
              "python-control `stability_margins` (and disk margin) for the inner pressure loop, "
              "the linear controller's loops, each MPC's equivalent loop",
              "reported; GM >= 6 dB, PM >= 30 deg (*)", True,
              ("tests/test_analysis.py::test_margins_match_independent_frequency_response",),
              measure="section:hpea_analysis.analysis.loops:loops_section", quick=True, sections=("loops",)),
    CheckSpec("V5", "Bandwidth of each loop", "python-control closed-loop -3 dB bandwidth",
              "reported; inner loop faster than the outer loop by >= 3x (*)", True,
              ("tests/test_analysis.py::test_bandwidth_matches_independent_evaluation",),
              measure="section:hpea_analysis.analysis.loops:loops_section", quick=True, sections=("loops",)),
    CheckSpec("V6", "QP answer certificate",
              "primal and dual residuals and gap computed by our own code from the KKT conditions",
              "<= 1e-6 (scaled) on every solve in the tests", False,
              (_T_PROP + "test_property_qp_certificate_and_bounds",
               _T_PROP + "test_kkt_certificate_agrees_with_an_independent_solver",
               "tests/test_qp.py::test_kkt_residuals_of_the_exact_hand_solution_and_of_perturbations"),
              measure="qp_properties", quick=True, always=True),
    CheckSpec("V7", "Hard input bounds", "every QP solution and every applied input, fallbacks included",
              "QP: <= 1e-6 beyond; applied: never beyond", False,
              (_T_PROP + "test_property_qp_certificate_and_bounds",
               _T_PROP + "test_property_closed_loop_inputs_usable_and_in_bounds",
               _T_FAULT + "test_fault_fallback_in_the_same_sample"),
              measure="qp_properties", quick=True, always=True),
    CheckSpec("V8", "Rate bounds (MPC2)", "every applied input change", "within Delta-u bounds + 1e-6",
              False, (_T_PROP + "test_property_qp_certificate_and_bounds",
                      _T_PROP + "test_property_closed_loop_inputs_usable_and_in_bounds"),
              measure="qp_properties", quick=True, always=True),
    CheckSpec("V9", "Soft state bounds exact",
              "slack is zero whenever the hard-constrained QP is feasible", "slack <= 1e-6", False,
              (_T_PROP + "test_property_soft_constraints_exact",
               _T_PROP + "test_v9_strict_at_the_found_counterexample",
               "tests/test_mpc.py::test_v9_soft_state_bounds_are_exact"),
              measure="qp_properties", quick=True, always=True),
    CheckSpec("V10", "Recursive feasibility (hypothesis)",
              "random initial states, references and previous inputs, long closed-loop runs",
              "every sample returns a usable input; conflicting settings rejected when the "
              "controller is built", False,
              (_T_PROP + "test_property_closed_loop_inputs_usable_and_in_bounds",
               _T_PROP + "test_property_settings_rejected_at_build_or_feasible",
               _T_PROP + "test_conflicting_settings_rejected_at_build",
               "tests/test_mpc.py::test_invalid_or_conflicting_settings_rejected_at_build"),
              measure="qp_properties", quick=True, always=True),
    CheckSpec("V11", "Jacobians (hypothesis)",
              "symbolic Jacobians vs central finite differences of the numeric plant, away from kinks",
              "rel. error <= 1e-5", False,
              ("tests/test_linear.py::test_plant_jacobian_matches_central_differences_hypothesis",
               _T_VER + "test_jacobian_measurement_detects_an_error"),
              measure="jacobians", quick=True),
    CheckSpec("V12", "Appendix A as printed",
              "every element of (A1)-(A9) vs the derivation at (16) and at other points",
              "each element matches, or is listed as a discrepancy with its size", False,
              ("tests/test_appendix_a.py::test_every_element_has_a_verdict_and_discrepancies_are_listed",),
              measure="section:hpea_analysis.analysis.appendix_a:audit_section", quick=True, sections=("audit",)),
    CheckSpec("V13", "Linearization validity",
              "one-step and N_p-step prediction error of each linear model vs the plant over the "
              "operating envelope", "map reported; region where error < 10 % named (*)", True,
              ("tests/test_accuracy.py::test_maps_cover_every_model_and_name_a_region",),
              measure="section:hpea_analysis.analysis.accuracy:accuracy_section", quick=True, sections=("accuracy",)),
    CheckSpec("V14", "Integrator convergence",
              "plant at 0.5, 0.25, 0.125 ms vs a fine reference on smooth and stick-slip cases",
              "error falls with the step; <= 1e-3 relative at 0.5 ms on smooth cases (*)", True,
              ("tests/test_plant.py::test_step_halving_convergence",),
              measure="plant", quick=True, sections=("plant_checks",)),
    CheckSpec("V15", "Mass balance", "chamber air mass PV/RT vs integrated valve flow",
              "<= 1e-6 relative", False, ("tests/test_plant.py::test_mass_balance",),
              measure="plant", quick=True, sections=("plant_checks",)),
    CheckSpec("V16", "Orifice flow invariants (hypothesis)",
              "continuity at P_d/P_u = P_cr, sign, zero at equal pressures, choked flow independent "
              "of downstream pressure", "jump <= 1e-9 relative", False,
              ("tests/test_plant.py::test_flow_continuity_derived_constants",
               "tests/test_plant.py::test_zero_flow_at_equal_pressure_and_sign",
               "tests/test_plant.py::test_choked_flow_independent_of_downstream"),
              measure="plant", quick=True, sections=("plant_checks",)),
    CheckSpec("V17", "Stick-slip",
              "below static friction the load stays put; above it breaks away; friction never adds "
              "energy", "exact stick; F_f * v <= 0", False, ("tests/test_plant.py::test_stick_slip",),
              measure="plant", quick=True, sections=("plant_checks",)),
    CheckSpec("V18", "Real time", "per-sample controller time over >= 10,000 samples, this machine",
              "p99 <= 0.5 Ts, max <= Ts, per controller", False, (), timing=True,
              measure="real_time"),
    CheckSpec("V19", "Solver faults", "injected max-iteration, infeasible, numerical failure, NaN result",
              "fallback in the same sample; applied input finite and in bounds; counted and reported",
              False, (_T_FAULT + "test_fault_fallback_in_the_same_sample",
                      _T_FAULT + "test_persistent_fault_shifts_then_holds_then_recovers",
                      _T_FAULT + "test_real_piqp_max_iterations_setting",
                      _T_FAULT + "test_budget_overrun_detected_and_counted",
                      "tests/test_mpc.py::test_v19_fallback_shifted_plan_then_hold",
                      "tests/test_qp.py::test_injected_faults_are_reported_and_force_a_fresh_setup"),
              measure="faults", quick=True, always=True),
    CheckSpec("V20", "Non-finite data (hypothesis)", "NaN/inf in measurements, references, parameters",
              "never reaches the solver; clear error or documented safe action", False,
              (_T_BAD + "test_property_nonfinite_measurement_never_reaches_the_solver",
               _T_BAD + "test_property_nonfinite_parameter_rejected",
               _T_BAD + "test_nonfinite_reference_rejected_before_the_run",
               "tests/test_mpc.py::test_v20_nonfinite_observation_never_reaches_the_solver"),
              measure="nonfinite", quick=True, always=True),
    CheckSpec("V21", "Invalid parameter files",
              "one bad field per case: non-positive mass, areas, lengths, time constants; "
              "P_s <= P_atm; NaN; unknown key; wrong type",
              "error naming the field and value, CLI exit 2, no traceback, before any simulation",
              False, ("tests/test_params.py::test_invalid_parameter_file_names_field",
                      _T_BAD + "test_parameter_file_mutation_names_the_field",
                      _T_BAD + "test_parameter_file_mutation_cli_exit_2_writes_nothing",
                      _T_BAD + "test_scenario_file_mutation_cli_exit_2_writes_nothing",
                      _T_BAD + "test_reference_csv_mutation_cli_exit_2_writes_nothing",
                      _T_BAD + "test_real_entry_point_no_traceback"),
              measure="invalid_inputs", quick=True, always=True),
    CheckSpec("V22", "End stops", "drive into each stop", "position stays within the stroke; no NaN",
              False, ("tests/test_plant.py::test_end_stops",), measure="plant", quick=True,
              sections=("plant_checks",)),
    CheckSpec("V23", "Golden closed-loop runs", "seeded short runs of all four controllers vs stored .npz",
              "rtol from solver accuracy", False, ("tests/test_golden.py::test_golden_run",),
              measure="golden", quick=True),
    CheckSpec("V24", "Reproducibility", "two `make report` runs", "results identical except timing fields",
              False, ("tests/test_report.py::test_two_runs_identical_except_timing",),
              unmeasured_reason="no earlier report to compare with: the report's reproducibility "
                                "section measures V24 against the previous report in the output "
                                "folder (run `make report` twice); tests/test_report.py compares "
                                "repeated quick reports"),
)

REGISTRY_BY_ID = {s.id: s for s in REGISTRY}


def parse_verification_md(text: str) -> list[dict[str, str]]:
    """Rows of the VERIFICATION.md table: ``{"id", "check", "how", "pass"}`` per ``| V.. |`` line."""
    out = []
    for line in text.splitlines():
        m = re.match(r"^\|\s*(V\d+)\s*\|(.*)\|\s*$", line.strip())
        if not m:
            continue
        cells = [c.strip() for c in m.group(2).split("|")]
        if len(cells) != 3:
            raise ValueError(f"VERIFICATION.md row {m.group(1)}: expected 4 cells, got {len(cells) + 1}")
        out.append({"id": m.group(1), "check": cells[0], "how": cells[1], "pass": cells[2]})
    return out


# ============================================================================ rows

@dataclass
class Row:
    """One row of the verification table: the registry entry and the records that measure it.

    ``primary`` are the records whose id equals the row id (or, when there are none, whose id
    starts with ``"<id>-"``); they decide ``passed``. ``supplementary`` are further records
    with a sub-id (e.g. ``"V16-T1"``, a finding about the paper's rounded constants) shown
    with the row but not deciding it.
    """

    spec: CheckSpec
    primary: list = field(default_factory=list)
    supplementary: list = field(default_factory=list)
    source: str = ""

    @property
    def measured(self) -> bool:
        return bool(self.primary) and not any(_is_not_measured(c) for c in self.primary)

    @property
    def passed(self) -> bool:
        return self.measured and all(bool(c.passed) for c in self.primary)

    @property
    def figure(self):
        if not self.primary:
            return NOT_MEASURED
        if len(self.primary) == 1:
            return self.primary[0].figure
        return [c.figure for c in self.primary]

    def figure_text(self) -> str:
        if not self.primary:
            return NOT_MEASURED
        parts = [_fmt_fig(c.figure) for c in self.primary]
        if len(parts) == 1:
            return parts[0]
        return "; ".join(f"{c.what}: {p}" for c, p in zip(self.primary, parts))

    @property
    def tests(self) -> list[str]:
        t = list(self.spec.tests)
        for c in self.primary:
            for n in str(c.test).split(","):
                n = n.strip()
                if n and n not in t:
                    t.append(n)
        return t


def _is_not_measured(c: CheckResult) -> bool:
    return isinstance(c.figure, str) and c.figure.startswith(NOT_MEASURED)


def _fmt_fig(v) -> str:
    """A figure as the report tables print it."""
    return _fmt(bool(v) if isinstance(v, np.bool_) else v)


def not_measured(spec: CheckSpec, reason: str) -> CheckResult:
    """A failing record for a row that could not be measured (VERIFICATION.md: never skipped)."""
    return CheckResult(spec.id, spec.check, f"{NOT_MEASURED}: {reason}" if reason else NOT_MEASURED,
                       spec.threshold, False, ", ".join(spec.tests) or "none yet",
                       own_threshold=spec.own_threshold, details={"reason": reason})


def _row_of(check_id: str) -> str:
    m = re.match(r"^(V\d+)", str(check_id))
    return m.group(1) if m else str(check_id)


def assemble_rows(checks_by_source: Iterable[tuple[str, CheckResult]],
                  registry: tuple[CheckSpec, ...] = REGISTRY) -> list[Row]:
    """One :class:`Row` per registry entry from ``(source section, record)`` pairs.

    A record whose id matches no registry row raises ``ValueError`` (a typo in a section must
    not vanish from the table).
    """
    rows = {s.id: Row(s) for s in registry}
    exact: dict[str, list] = {k: [] for k in rows}
    sub: dict[str, list] = {k: [] for k in rows}
    src: dict[str, list] = {k: [] for k in rows}
    for source, c in checks_by_source:
        rid = _row_of(c.id)
        if rid not in rows:
            raise ValueError(f"check record id {c.id!r} (from {source!r}) matches no VERIFICATION.md row")
        (exact if c.id == rid else sub)[rid].append(c)
        if source not in src[rid]:
            src[rid].append(source)
    for rid, row in rows.items():
        if exact[rid]:
            row.primary, row.supplementary = exact[rid], sub[rid]
        else:
            row.primary, row.supplementary = sub[rid], []
        row.source = ", ".join(src[rid])
    return [rows[s.id] for s in registry]


def records(rows: list[Row]) -> list[dict[str, Any]]:
    """``verification.json`` records: id, what, passed, figure (``figure_ms`` for timing rows),
    threshold, own_threshold, test, source, parts (one per primary record)."""
    out = []
    for r in rows:
        rec: dict[str, Any] = {"id": r.spec.id, "what": r.spec.check, "passed": bool(r.passed),
                               "measured": bool(r.measured), "threshold": r.spec.threshold,
                               "own_threshold": bool(r.spec.own_threshold), "test": r.tests,
                               "source": r.source or "none"}
        key = "figure_ms" if r.spec.timing and r.measured else "figure"
        rec[key] = _json_fig(r.figure)
        if r.spec.timing and r.measured:
            rec["figure"] = "wall-clock (see figure_ms and timings.json)"
        if len(r.primary) > 1 or r.supplementary:
            parts = []
            for c in r.primary + r.supplementary:
                pk = "figure_ms" if r.spec.timing else "figure"
                parts.append({"id": c.id, "what": c.what, pk: _json_fig(c.figure),
                              "passed": bool(c.passed), "threshold": c.threshold,
                              "decides_row": c in r.primary})
            rec["parts"] = parts
        out.append(rec)
    return out


def _json_fig(v):
    if isinstance(v, (list, tuple)):
        return [_json_fig(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else str(f)
    return str(v)


# ============================================================================ input-file mutations

@dataclass(frozen=True)
class Mutation:
    """One invalid variant of a valid input file.

    ``target`` is ``"params"``, ``"scenario"`` or ``"csv"``; ``name`` a short label; the error
    message must contain every string of ``needles`` (the field, and the value or the line);
    ``content`` is the whole file (text, or bytes for an encoding error); ``stage`` is where
    the error is detected: ``"load"`` (reading the file) or ``"run"`` (the stroke check of
    the sampled reference, still before any simulation).
    """

    target: str
    name: str
    needles: tuple
    content: Any
    stage: str = "load"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as a TOML value")


def params_to_toml(p: Params) -> str:
    """A complete parameter file: every field of ``p`` as ``name = value`` (SI units)."""
    lines = ["# every field of the parameter set (SI units)"]
    for f in fields(p):
        lines.append(f"{f.name} = {_toml_value(getattr(p, f.name))}")
    return "\n".join(lines) + "\n"


def _rep(v) -> str:
    """How the validators print a value: TOML numbers of float fields arrive as floats."""
    return repr(v)


def _bad_values(kind: str, default) -> list[tuple[Any, str]]:
    """(bad value, its repr in the error message) for one scalar field kind."""
    from hpea_analysis.params import CHOICE, FINITE, FRACTION, NONNEG, POS, POSINT

    nan, inf = float("nan"), float("inf")
    common = [(nan, "nan"), (inf, "inf"), ("text", "'text'"), (True, "True")]
    if kind == POS:
        neg = -abs(float(default)) if default else -1.0
        return [(0.0, "0.0"), (neg, repr(neg)), (-inf, "-inf"), ([1, 2], "[1, 2]")] + common
    if kind == NONNEG:
        neg = -abs(float(default)) if default else -1.0
        return [(neg, repr(neg)), (-inf, "-inf")] + common
    if kind == FINITE:
        return [(-inf, "-inf")] + common
    if kind == FRACTION:
        return [(0.0, "0.0"), (1.0, "1.0"), (1.5, "1.5"), (-0.5, "-0.5")] + common
    if kind == POSINT:
        return [(0, "0"), (-3, "-3"), (1.5, "1.5"), (nan, "nan"), ("text", "'text'"), (True, "True")]
    if kind == CHOICE:
        return [("bogus", "'bogus'"), (1, "1"), (True, "True")]
    raise ValueError(kind)


def parameter_mutations(p: Params = TABLE1) -> list[Mutation]:
    """Every single-field mutation of the complete parameter file of ``p`` (V20, V21).

    Per field, by its validation kind: zero / negative / non-finite / wrong type / list for a
    number (positive fields), out-of-range (fractions, integers), unknown choice; per vector
    field: wrong length, a scalar, a NaN, a string or a negative element. Then the
    cross-field conditions (P_s <= P_atm, F_kf > F_sf, Delta-u signs, periods not multiples
    of the plant step), unknown and misspelled keys, a key given twice, broken TOML and a file
    that is not UTF-8.
    """
    from hpea_analysis.params import FINITE, NONNEG, POS

    base = params_to_toml(p)
    lines = base.splitlines()
    idx = {f.name: i for i, f in enumerate(fields(p), start=1)}
    out: list[Mutation] = []

    def with_line(name: str, rhs: str) -> str:
        new = list(lines)
        new[idx[name]] = f"{name} = {rhs}"
        return "\n".join(new) + "\n"

    for f in fields(p):
        m = f.metadata
        kind = m["kind"]
        default = getattr(p, f.name)
        if "length" in m:
            n = m["length"]
            good = list(default)
            cases = [(good + [good[-1]], ()), (float(good[0]), (_rep(float(good[0])),)),
                     ([float("nan")] + good[1:], ("nan",)), (["a"] + good[1:], ("'a'",))]
            if n > 1:
                cases.append((good[:-1], ()))
            if kind in (POS, NONNEG):
                cases.append(([-1.0] + good[1:], ("-1.0",)))
            if kind == FINITE:
                cases.append(([float("inf")] + good[1:], ("inf",)))
            for v, vals in cases:
                out.append(Mutation("params", f"{f.name} = {_toml_value(v)}", (f.name,) + vals,
                                    with_line(f.name, _toml_value(v))))
            continue
        for v, rep in _bad_values(kind, default):
            out.append(Mutation("params", f"{f.name} = {_toml_value(v)}", (f.name, rep),
                                with_line(f.name, _toml_value(v))))
    # cross-field conditions
    out.append(Mutation("params", "P_s = P_atm", ("P_s", repr(float(p.P_atm))),
                        with_line("P_s", repr(float(p.P_atm)))))
    below = 0.9 * p.P_atm
    out.append(Mutation("params", "P_s < P_atm", ("P_s", repr(below)), with_line("P_s", repr(below))))
    above = p.F_sf + 1.0
    out.append(Mutation("params", "F_kf > F_sf", ("F_kf", repr(above)), with_line("F_kf", repr(above))))
    s2 = MPC2Settings()
    du = [abs(s2.du_min[0])] + list(s2.du_min[1:])
    out.append(Mutation("params", "[mpc2] du_min > 0", ("du_min",),
                        base + f"\n[mpc2]\ndu_min = {_toml_value([float(x) for x in du])}\n"))
    bad_ts = s2.Ts + 0.3 * p.dt_plant
    out.append(Mutation("params", "[mpc2] Ts not a multiple of dt_plant", ("Ts", repr(bad_ts)),
                        base + f"\n[mpc2]\nTs = {bad_ts!r}\n"))
    # keys and syntax
    out.append(Mutation("params", "unknown key", ("bogus_key", "unknown parameter"), base + "bogus_key = 1.0\n"))
    out.append(Mutation("params", "misspelled key", ("M_L", "m_L"), base.replace("\nm_L =", "\nM_L =", 1)))
    out.append(Mutation("params", "key given twice (table)", ("m_L", "given twice"),
                        base + f"[plant]\nm_L = {p.m_L!r}\n"))
    broken = list(lines)
    broken[idx["m_L"]] = "m_L = = 3"
    out.append(Mutation("params", "broken TOML", ("not valid TOML", f"line {idx['m_L'] + 1}"),
                        "\n".join(broken) + "\n"))
    out.append(Mutation("params", "not UTF-8", ("UTF-8",), base.encode("utf-8") + b"\n# \xff\xfe\n"))
    return out


def _scenario_text(mapping: dict) -> str:
    lines = []
    for k, v in mapping.items():
        if k != "segment":
            lines.append(f"{k} = {_toml_value(v)}")
    seg = mapping.get("segment")
    if isinstance(seg, list) and seg and all(isinstance(s, dict) for s in seg):
        for s in seg:
            lines += ["", "[[segment]]"] + [f"{k} = {_toml_value(v)}" for k, v in s.items()]
    elif "segment" in mapping:
        lines.append(f"segment = {_toml_value(seg)}")
    return "\n".join(lines) + "\n"


def scenario_mutations() -> list[Mutation]:
    """Every single-field mutation of the paper-like scenario file (V20, V21).

    Per segment and key: non-finite, string and boolean values, non-positive durations and
    frequencies, an unknown type, a non-string label, the key removed (required keys), an
    unknown key; top-level keys; no segments; a step beyond the stroke (detected when the
    reference is sampled, before any simulation).
    """
    from hpea_analysis.sim.scenarios import paper_scenario

    base = paper_scenario().to_mapping()
    out: list[Mutation] = []

    def mutated(fn) -> str:
        m = json.loads(json.dumps(base))
        fn(m)
        return _scenario_text(m)

    required = {"step": ("to_m", "duration_s"), "hold": ("duration_s",),
                "sine": ("amplitude_m", "frequency_hz", "duration_s")}
    seen_kinds = set()
    for i, seg in enumerate(base["segment"]):
        kind = seg["type"]
        if kind in seen_kinds:  # one segment of each type carries every mutation
            continue
        seen_kinds.add(kind)
        where = f"segment {i + 1}"
        for key in required[kind]:
            bad = [(float("nan"), "nan"), (float("inf"), "inf"), (float("-inf"), "-inf"),
                   ("text", "'text'"), (True, "True")]
            if key in ("duration_s", "frequency_hz"):
                bad += [(0.0, "0.0"), (-1.0, "-1.0")]
            for v, rep in bad:
                out.append(Mutation("scenario", f"{where} {key} = {_toml_value(v)}", (where, key, rep),
                                    mutated(lambda m, i=i, key=key, v=v: m["segment"][i].__setitem__(key, v))))
            out.append(Mutation("scenario", f"{where} without {key}", (where, f"missing '{key}'"),
                                mutated(lambda m, i=i, key=key: m["segment"][i].pop(key))))
        out.append(Mutation("scenario", f"{where} unknown key", (where, "unknown key 'speed'"),
                            mutated(lambda m, i=i: m["segment"][i].__setitem__("speed", 1.0))))
        out.append(Mutation("scenario", f"{where} label = 5", (where, "label = 5"),
                            mutated(lambda m, i=i: m["segment"][i].__setitem__("label", 5))))
        for v, rep in (("ramp", "'ramp'"), (3, "3")):
            out.append(Mutation("scenario", f"{where} type = {v!r}", (where, "segment type", rep),
                                mutated(lambda m, i=i, v=v: m["segment"][i].__setitem__("type", v))))
        out.append(Mutation("scenario", f"{where} without type", (where, "missing 'type'"),
                            mutated(lambda m, i=i: m["segment"][i].pop("type"))))
    for v, rep in ((float("nan"), "nan"), (float("inf"), "inf"), ("zero", "'zero'"), (True, "True")):
        out.append(Mutation("scenario", f"start_m = {_toml_value(v)}", ("start_m", rep),
                            mutated(lambda m, v=v: m.__setitem__("start_m", v))))
    out.append(Mutation("scenario", "name = 3", ("name = 3",), mutated(lambda m: m.__setitem__("name", 3))))
    out.append(Mutation("scenario", "unknown top-level key", ("unknown key 'colour'",),
                        mutated(lambda m: m.__setitem__("colour", "red"))))
    out.append(Mutation("scenario", "no segments", ("no [[segment]]",), mutated(lambda m: m.pop("segment"))))
    out.append(Mutation("scenario", "segment = []", ("segment", "non-empty"),
                        mutated(lambda m: m.__setitem__("segment", []))))
    out.append(Mutation("scenario", "segment = 'x'", ("segment", "non-empty"),
                        mutated(lambda m: m.__setitem__("segment", "x"))))
    step = next(i for i, s in enumerate(base["segment"]) if s["type"] == "step")
    out.append(Mutation("scenario", "step beyond the stroke", ("x_d = 0.2", "outside the stroke"),
                        mutated(lambda m: m["segment"][step].__setitem__("to_m", 0.2)), stage="run"))
    out.append(Mutation("scenario", "broken TOML", ("not valid TOML",),
                        _scenario_text(base).replace("[[segment]]", "[[segment]", 1)))
    out.append(Mutation("scenario", "not UTF-8", ("UTF-8",), _scenario_text(base).encode() + b"\n# \xff\n"))
    return out


#: The valid reference CSV the CSV mutations start from (a 20 mm ramp and back, 0.5 s).
BASE_CSV = ("t,x_d,v_d,a_d\n0,0,0,0\n0.1,0.004,0.04,0\n0.2,0.008,0.04,0\n0.3,0.012,0.04,0\n"
            "0.4,0.016,0.04,0\n0.5,0.02,0,0\n")


def reference_csv_mutations() -> list[Mutation]:
    """Every single-cell and structural mutation of :data:`BASE_CSV` (V20, V21).

    Each data cell replaced by ``nan``, ``inf``, ``-inf``, a word or nothing; a row with a cell
    missing or one too many; unknown, duplicate and missing columns; time not strictly
    increasing or not starting at 0; no data rows, one row, an empty file, a position beyond
    the stroke (detected when the reference is sampled, before any simulation), not UTF-8.
    """
    rows = [r.split(",") for r in BASE_CSV.strip().splitlines()]
    header, data = rows[0], rows[1:]
    out: list[Mutation] = []

    def text(h, d) -> str:
        return "\n".join(",".join(r) for r in [h] + d) + "\n"

    for r in range(len(data)):
        line = r + 2
        for c, col in enumerate(header):
            for bad, what in (("nan", "is not finite"), ("inf", "is not finite"),
                              ("-inf", "is not finite"), ("abc", "is not a number"), ("", "is not a number")):
                d = [list(x) for x in data]
                d[r][c] = bad
                out.append(Mutation("csv", f"line {line} {col} = {bad!r}",
                                    (f"line {line}", f"column {col!r}", repr(bad), what), text(header, d)))
    d = [list(x) for x in data]
    d[2] = d[2][:-1]
    out.append(Mutation("csv", "row with a cell missing", ("line 4", "3 values for 4 columns"), text(header, d)))
    d = [list(x) for x in data]
    d[2] = d[2] + ["0"]
    out.append(Mutation("csv", "row with a cell too many", ("line 4", "5 values for 4 columns"), text(header, d)))
    out.append(Mutation("csv", "unknown column", ("unknown column 'x'",),
                        text(["t", "x"] + header[2:], data)))
    out.append(Mutation("csv", "duplicate column", ("duplicate column",), text(header[:3] + ["x_d"], data)))
    out.append(Mutation("csv", "missing x_d", ("missing column 'x_d'",),
                        text([header[0]] + header[2:], [[r[0]] + r[2:] for r in data])))
    out.append(Mutation("csv", "missing t", ("missing column 't'",), text(header[1:], [r[1:] for r in data])))
    d = [list(x) for x in data]
    d[3][0] = d[2][0]
    out.append(Mutation("csv", "time repeated", ("line 5", "not strictly increasing"), text(header, d)))
    d = [list(x) for x in data]
    d[3][0], d[2][0] = d[2][0], d[3][0]
    out.append(Mutation("csv", "time decreasing", ("line 5", "not strictly increasing"), text(header, d)))
    d = [list(x) for x in data]
    d[0][0] = "0.05"
    out.append(Mutation("csv", "time not starting at 0", ("line 2", "must start at t = 0"), text(header, d)))
    out.append(Mutation("csv", "header only", ("no data rows",), text(header, [])))
    out.append(Mutation("csv", "one data row", ("at least two data rows",), text(header, data[:1])))
    out.append(Mutation("csv", "empty file", ("empty file",), ""))
    d = [list(x) for x in data]
    d[4][1] = "0.2"
    out.append(Mutation("csv", "position beyond the stroke", ("outside the stroke",), text(header, d),
                        stage="run"))
    out.append(Mutation("csv", "not UTF-8", ("UTF-8",), BASE_CSV.encode() + b"0.6,\xff,0,0\n"))
    return out


def write_mutation(m: Mutation, folder: Path) -> Path:
    """Write a mutation's file into ``folder``; returns its path."""
    suffix = ".csv" if m.target == "csv" else ".toml"
    path = Path(folder) / f"{m.target}{suffix}"
    if isinstance(m.content, bytes):
        path.write_bytes(m.content)
    else:
        path.write_text(m.content, encoding="utf-8")
    return path


def load_mutation(m: Mutation, path: Path, params: Params = TABLE1):
    """Load a mutated file the way the CLI does (file reader, then the stroke check)."""
    from hpea_analysis.sim.scenarios import load_reference_csv, load_scenario
    from hpea_analysis.sim.loop import SimOptions, run

    if m.target == "params":
        return load_config(path).params
    src = load_scenario(path) if m.target == "scenario" else load_reference_csv(path)
    # the closed loop checks the sampled reference against the stroke before it builds the
    # controller; one plant step is all that runs when the reference is valid
    run("linear", src, params, SimOptions(duration=params.dt_plant))
    return src


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``hpea`` in this process: (exit status, stdout, stderr)."""
    from hpea_analysis.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return int(rc), out.getvalue(), err.getvalue()


def cli_rejects(m: Mutation, folder: Path) -> tuple[bool, str]:
    """Feed a mutation to ``hpea simulate`` (params, scenario or reference) with output paths;
    True when the exit status is 2, stderr is one ``hpea: error:`` line with every needle, and
    no output file exists afterwards. Returns ``(ok, stderr)``."""
    folder = Path(folder)
    path = write_mutation(m, folder)
    res, ts = folder / "result.json", folder / "ts.csv"
    argv = ["simulate", "--controller", "linear", "--out", str(res), "--timeseries", str(ts)]
    if m.target == "params":
        argv += ["--params", str(path)]
    elif m.target == "scenario":
        argv += ["--scenario", str(path)]
    else:
        argv += ["--reference", str(path)]
    rc, _, err = run_cli(argv)
    lines = err.strip().splitlines()
    ok = (rc == 2 and len(lines) == 1 and lines[0].startswith("hpea: error:")
          and all(n in lines[0] for n in m.needles) and not res.exists() and not ts.exists()
          and "Traceback" not in err)
    return ok, err.strip()


# ============================================================================ solver-session doubles

class SpySession:
    """A :class:`~hpea_analysis.control.qp.SolverSession` that forwards to a real one and
    records every call, and whether any vector it received held a NaN (or a non-finite ``c``
    or ``b``): the V20 witness that non-finite data never reaches the solver.

    ``calls`` counts ``setup``/``update``/``solve``; ``nonfinite_calls`` lists the calls that
    carried non-finite data.
    """

    def __init__(self, inner):
        self.inner = inner
        self.calls = {"setup": 0, "update": 0, "solve": 0}
        self.nonfinite_calls: list[str] = []

    @staticmethod
    def _bad(name, v) -> bool:
        a = np.asarray(v, dtype=float)
        if name in ("c", "b", "P", "A", "G"):
            return not bool(np.all(np.isfinite(a)))
        return bool(np.isnan(a).any())

    def setup(self, problem) -> None:
        self.calls["setup"] += 1
        for name in ("P", "c", "A", "b", "G", "h_l", "h_u", "x_l", "x_u"):
            if self._bad(name, getattr(problem, name)):
                self.nonfinite_calls.append(f"setup:{name}")
        self.inner.setup(problem)

    def update(self, **vectors) -> None:
        self.calls["update"] += 1
        for name, v in vectors.items():
            if v is not None and self._bad(name, v):
                self.nonfinite_calls.append(f"update:{name}")
        self.inner.update(**vectors)

    def solve(self):
        self.calls["solve"] += 1
        return self.inner.solve()


#: Injected faults: kind -> the status the guarded QP must report.
FAULT_KINDS = {
    "max_iter": "max_iter_reached",      # PIQP's answer relabelled PIQP_MAX_ITER_REACHED
    "infeasible": "primal_infeasible",   # data made infeasible below the guard (real PIQP)
    "numerics": "numerics",              # PIQP_NUMERICS
    "nan_result": "nonfinite_result",    # "solved" with a NaN in the answer
    "exception": "solver_exception",     # the session raises
    "bad_shape": "bad_result_shape",     # "solved" with a truncated answer
    "wrong_answer": "bound_violation",   # "solved" with an answer beyond a bound
}


class FaultSession:
    """A solver session that forwards to a real PIQP session and injects ``faults``.

    ``faults`` maps the 0-based index of a ``solve()`` call to a kind of :data:`FAULT_KINDS`,
    or ``"slow"`` (sleep ``delay_s`` before solving, for the time-budget check). The infeasible
    fault changes the data *below* the guard (a variable's lower bound above its upper bound)
    and lets the real PIQP find it primal infeasible; the guard then re-runs ``setup()`` with
    clean data on the next sample.
    """

    def __init__(self, inner, faults: dict[int, str], delay_s: float = 0.0):
        unknown = set(faults.values()) - set(FAULT_KINDS) - {"slow"}
        if unknown:
            raise ValueError(f"unknown fault kinds {sorted(unknown)}")
        self.inner = inner
        self.faults = dict(faults)
        self.delay_s = float(delay_s)
        self.n_solve = 0
        self.injected: list[tuple[int, str]] = []
        self._x_l = self._x_u = None

    def setup(self, problem) -> None:
        self._x_l = np.array(problem.x_l, dtype=float)
        self._x_u = np.array(problem.x_u, dtype=float)
        self.inner.setup(problem)

    def update(self, **vectors) -> None:
        for k in ("x_l", "x_u"):
            if vectors.get(k) is not None:
                setattr(self, "_" + k, np.array(vectors[k], dtype=float))
        self.inner.update(**vectors)

    def solve(self):
        from hpea_analysis.control.qp import RawResult

        k = self.n_solve
        self.n_solve += 1
        kind = self.faults.get(k)
        if kind is None:
            return self.inner.solve()
        self.injected.append((k, kind))
        if kind == "slow":
            time.sleep(self.delay_s)
            return self.inner.solve()
        if kind == "exception":
            raise RuntimeError("injected solver crash")
        if kind == "infeasible":
            i = int(np.flatnonzero(np.isfinite(self._x_u))[0])
            xl = self._x_l.copy()
            xl[i] = self._x_u[i] + 1.0  # lower bound above the upper bound
            self.inner.update(x_l=xl)
            return self.inner.solve()
        raw = self.inner.solve()
        if kind == "max_iter":
            return dataclasses.replace(raw, status="PIQP_MAX_ITER_REACHED")
        if kind == "numerics":
            return dataclasses.replace(raw, status="PIQP_NUMERICS")
        x = np.array(raw.x, dtype=float)
        if kind == "nan_result":
            x[0] = np.nan
            return dataclasses.replace(raw, status="PIQP_SOLVED", x=x)
        if kind == "bad_shape":
            return dataclasses.replace(raw, status="PIQP_SOLVED", x=x[:-1])
        if kind == "wrong_answer":
            fin = np.isfinite(self._x_u)
            x[fin] = self._x_u[fin] + 0.5
            return dataclasses.replace(raw, status="PIQP_SOLVED", x=x)
        raise AssertionError(kind)  # pragma: no cover


def spy_factory(store: list):
    """A session factory for ``build_mpc(session_factory=...)`` that wraps PIQP in a
    :class:`SpySession` and appends every session it makes to ``store``."""
    from hpea_analysis.control.qp import PIQPSession

    def make(settings):
        s = SpySession(PIQPSession(settings))
        store.append(s)
        return s
    return make


def fault_factory(faults: dict[int, str], store: list, delay_s: float = 0.0):
    """A session factory injecting ``faults`` (see :class:`FaultSession`)."""
    from hpea_analysis.control.qp import PIQPSession

    def make(settings):
        s = FaultSession(PIQPSession(settings), faults, delay_s)
        store.append(s)
        return s
    return make


# ============================================================================ draws

MPC_NAMES = ("mpc1", "mpc2", "mpc3")


def _observation(p: Params, x_p, v, P_A, P_B, x_d, F_p=None):
    from hpea_analysis.control.base import Observation
    from hpea_analysis.model.plant import Plant

    x_d = np.asarray(x_d, dtype=float)
    if F_p is None:
        F_p = Plant(p).pneumatic_force(np.array([x_p, v, P_A, P_B, 0, 0, 0, 0], dtype=float))
    z = np.zeros_like(x_d)
    return Observation(t=0.0, x_p=float(x_p), v=float(v), P_A=float(P_A), P_B=float(P_B),
                       F_p=float(F_p), x_d=x_d, v_d=z, a_d=z)


def draw_sample(rng: np.random.Generator, mpc, p: Params, near_bounds: bool = False):
    """A random QP sample for ``mpc`` over the operating envelope: ``(obs, u_prev)``.

    Position within the stroke, velocity within +/-0.5 m/s, chamber pressures in
    [P_atm, P_s] (``near_bounds``: within 3 % of the range of a bound, on either side, and the
    position near a stop moving towards it), a reference preview of N_p + 1 samples (constant,
    ramp or sine, within the stroke) and a previous input within the input bounds (absolute).
    """
    half = 0.5 * p.L_S
    span = p.P_s - p.P_atm
    if near_bounds:
        side = rng.choice([-1.0, 1.0])
        x_p = side * half * rng.uniform(0.9, 1.0)
        v = side * rng.uniform(0.0, 0.6)
        P = []
        for _ in range(2):
            edge = p.P_atm if rng.random() < 0.5 else p.P_s
            P.append(edge + rng.uniform(-0.03, 0.03) * span)
        P_A, P_B = max(P[0], 0.5 * p.P_atm), max(P[1], 0.5 * p.P_atm)
    else:
        x_p = rng.uniform(-0.93, 0.93) * half
        v = rng.uniform(-0.5, 0.5)
        P_A, P_B = rng.uniform(p.P_atm, p.P_s, 2)
    N = mpc.horizon
    k = np.arange(N + 1) * mpc.Ts
    shape = rng.integers(3)
    x0 = float(np.clip(x_p + rng.uniform(-0.05, 0.05), -0.95 * half, 0.95 * half))
    if shape == 0:
        x_d = np.full(N + 1, x0)
    elif shape == 1:
        x_d = x0 + rng.uniform(-0.4, 0.4) * k
    else:
        x_d = x0 + rng.uniform(0.0, 0.05) * np.sin(2 * np.pi * rng.uniform(0.5, 5.0) * k + rng.uniform(0, 6.3))
    x_d = np.clip(x_d, -half, half)
    lo, hi = np.asarray(mpc.settings.u_min, float), np.asarray(mpc.settings.u_max, float)
    u_prev = lo + rng.random(lo.size) * (hi - lo)
    return _observation(p, x_p, v, P_A, P_B, x_d), u_prev


def _model_data(mpc, obs, u_prev_abs):
    x = mpc.observation_to_state(obs)
    r, _ = mpc.reference_stack(obs)
    return x, r, np.asarray(u_prev_abs, float) - np.asarray(mpc.model.u_op, float)


def plan_excess(mpc, sol, u_prev_abs) -> tuple[float, float]:
    """Largest excess of a QP plan beyond the input bounds, in fractions of each input's scale
    (V7), and beyond the rate bounds (19) in input units [N] (V8; 0 without rate bounds)."""
    s = mpc.settings
    U = np.asarray(sol.u_plan, float) + np.asarray(mpc.model.u_op, float)
    sc = np.asarray(s.input_scale, float)
    lo, hi = np.asarray(s.u_min, float), np.asarray(s.u_max, float)
    ex_u = float(max(np.max((U - hi) / sc), np.max((lo - U) / sc), 0.0))
    ex_d = 0.0
    if s.du_min is not None:
        dU = np.diff(np.vstack([np.asarray(u_prev_abs, float)[None, :], U]), axis=0)
        ex_d = float(max(np.max(dU - np.asarray(s.du_max, float)),
                         np.max(np.asarray(s.du_min, float) - dU), 0.0))
    return ex_u, ex_d


def hard_qp_feasible(mpc, x, r, u_prev_model) -> bool | None:
    """Exact feasibility of the hard-constrained QP of ``mpc`` at one sample (V9), by a linear
    program (scipy HiGHS) on its constraint rows; None when the LP solver gives no verdict."""
    from scipy.optimize import linprog

    q, _ = mpc.hard_qp()
    u_prev_c = np.clip(u_prev_model, mpc._ul, mpc._uh)
    _, hl, hu = q.vectors(q.theta(x, r, u_prev_c))
    A, b = [], []
    for i in range(q.m):
        if np.isfinite(hu[i]):
            A.append(q.G[i]); b.append(hu[i])
        if np.isfinite(hl[i]):
            A.append(-q.G[i]); b.append(-hl[i])
    bounds = [(lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)
              for lo, hi in zip(q.x_l, q.x_u)]
    res = linprog(np.zeros(q.n), A_ub=np.array(A) if A else None, b_ub=np.array(b) if b else None,
                  bounds=bounds, method="highs")
    if res.status == 0:
        return True
    if res.status == 2:
        return False
    return None


# ============================================================================ measurers

def _build(name, p, **kw):
    from hpea_analysis.control.mpc import build_mpc

    return build_mpc(name, p, **kw)


def measure_hessians(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V1: smallest eigenvalue and condition number of each MPC's condensed Hessian."""
    det, worst, ok = {}, 0.0, True
    for name in MPC_NAMES:
        m = _build(name, p)
        ev = np.asarray(m.hessian_eigenvalues, float)
        cond = float(ev[-1] / ev[0]) if ev[0] > 0 else math.inf
        det[name] = {"min_eigenvalue": float(ev[0]), "max_eigenvalue": float(ev[-1]), "condition": cond,
                     "size": int(ev.size)}
        worst = max(worst, cond)
        ok &= bool(ev[0] > 0 and cond < 1e10)
    return [CheckResult("V1", "QP well-posed: condensed Hessians PD, cond < 1e10 (worst condition)",
                        worst, "positive definite, cond < 1e10", ok,
                        REGISTRY_BY_ID["V1"].tests[0], details=det)]


def measure_unconstrained_law(p: Params = TABLE1, quick: bool = True, seed: int = 2) -> list[CheckResult]:
    """V2: QP answer vs the closed-form law ``-H^-1 (F theta + f0)`` where no bound is active.

    Two families per MPC: the controller with its bounds (samples where the law's plan keeps
    every input, rate and state row strictly inside, margin 1e-3 of the scale), and the same
    controller with every input and rate bound widened 1000x (no bound can be active). The
    figure is the largest plan difference in fractions of each input's scale.
    """
    rng = np.random.default_rng(seed)
    n = 30 if quick else 150
    det, worst, fails = {}, 0.0, 0
    for name in MPC_NAMES:
        base = _build(name, p)
        s = base.settings
        lo, hi = np.asarray(s.u_min, float), np.asarray(s.u_max, float)
        wide_kw = {"allow_beyond_actuator": True,
                   "u_min": tuple(lo - 1e3 * (hi - lo)), "u_max": tuple(hi + 1e3 * (hi - lo)),
                   "soft_state_bounds": False}
        if s.du_min is not None:
            wide_kw.update(du_min=tuple(1e3 * np.asarray(s.du_min)), du_max=tuple(1e3 * np.asarray(s.du_max)))
        variants = {"bounds": base, "widened": _build(name, p, **wide_kw)}
        for label, m in variants.items():
            # MPC1's valve commands sit on their lower bound 0 (one valve of each pair is
            # closed) wherever a chamber is charged or vented: with its own bounds the law is
            # checked only where a sample with every bound inactive exists
            need = label == "widened" or name != "mpc1"
            law = m.unconstrained_law()
            q = m.qp
            sc = np.tile(q.scale, q.N)
            used, diffs = 0, []
            for _ in range(n * (20 if label == "bounds" else 1)):
                if used >= n:
                    break
                obs, u_prev = draw_sample(rng, base, p)
                if label == "bounds":
                    # small moves around the current position, previous input mid-range
                    u_prev = 0.5 * (lo + hi) + 0.1 * (u_prev - 0.5 * (lo + hi))
                    obs = dataclasses.replace(obs, v=0.1 * obs.v, x_d=obs.x_p + 0.02 * (obs.x_d - obs.x_p))
                x, r, up = _model_data(m, obs, u_prev)
                theta = q.theta(x, r, up)
                U = law.K_plan @ theta + law.k_plan
                Ua = U.reshape(q.N, q.nu) + np.asarray(m.model.u_op, float)
                ms = m.settings
                inside = np.all(Ua > np.asarray(ms.u_min) + 1e-3 * q.scale) and np.all(Ua < np.asarray(ms.u_max) - 1e-3 * q.scale)
                if ms.du_min is not None:
                    d = np.diff(np.vstack([u_prev[None, :], Ua]), axis=0)
                    inside &= bool(np.all(d > np.asarray(ms.du_min) + 1e-3 * q.scale)
                                   and np.all(d < np.asarray(ms.du_max) - 1e-3 * q.scale))
                if ms.x_min is not None:
                    X = q.predict(x, U.reshape(q.N, q.nu)) + np.asarray(m.model.x_op, float)
                    xl, xh = np.asarray(ms.x_min, float), np.asarray(ms.x_max, float)
                    rng_ = np.where(np.isfinite(xh - xl), xh - xl, 1.0)
                    inside &= bool(np.all(X > xl + 1e-3 * rng_) and np.all(X < xh - 1e-3 * rng_))
                if not inside:
                    continue
                sol = m.solve_qp(x, r, up)
                used += 1
                if not sol.ok:
                    fails += 1
                    continue
                diffs.append(float(np.max(np.abs(sol.u_plan.ravel() - U) / sc)))
            d = max(diffs) if diffs else math.nan
            det[f"{name}_{label}"] = {"samples": used, "max_scaled_diff": d}
            if diffs:
                worst = max(worst, d)
            if used == 0 and need:
                fails += 1
    ok = fails == 0 and worst <= 1e-6
    det["qp_failures_or_missing_samples"] = fails
    return [CheckResult("V2", "unconstrained QP answer = closed-form law (max scaled plan difference)",
                        worst, "max abs diff <= 1e-6 (scaled)", ok,
                        REGISTRY_BY_ID["V2"].tests[0], details=det)]


class _Recorder:
    """Wraps a controller for :func:`~hpea_analysis.sim.loop.simulate` and keeps every
    command's status and info (the closed loop keeps only some of them)."""

    def __init__(self, ctrl, u_prev=None):
        self.ctrl = ctrl
        self.u_prev = None if u_prev is None else np.asarray(u_prev, float)
        self.name, self.Ts, self.kind, self.horizon = ctrl.name, ctrl.Ts, ctrl.kind, ctrl.horizon
        from hpea_analysis.control.base import ControllerStats  # no retries counted, as before
        self.command_space, self.stats = ctrl.command_space, ControllerStats
        self.previous_input = np.zeros(ctrl.command_space.size)  # rates measured from zero, as before
        self.log: list[tuple[str, str, dict]] = []

    def reset(self):
        if self.u_prev is None:
            self.ctrl.reset()
        else:
            self.ctrl.reset(u_prev=self.u_prev)
        self.log = []

    def step(self, obs):
        cmd = self.ctrl.step(obs)
        self.log.append((cmd.status, cmd.fallback, cmd.info.to_dict()))
        return cmd


def perturbed_params(rng: np.random.Generator, p: Params = TABLE1) -> Params:
    """Plant parameters perturbed within physical ranges (the controller's model is kept at
    the nominal mass and friction by :func:`nominal_model_settings`): load mass 0.7-1.5x,
    viscous friction 0.7-1.4x, static friction 0.6-1.4x with the kinetic/static ratio
    0.6-0.9, supply pressure 3.5-4.8 bar absolute (the controller knows P_s)."""
    m_L = p.m_L * rng.uniform(0.7, 1.5)
    C_v = p.C_v * rng.uniform(0.7, 1.4)
    F_sf = p.F_sf * rng.uniform(0.6, 1.4)
    F_kf = F_sf * rng.uniform(0.6, 0.9)
    P_s = rng.uniform(3.5e5, 4.8e5)
    return p.replace(m_L=m_L, C_v=C_v, F_sf=F_sf, F_kf=F_kf, P_s=P_s)


@dataclass(frozen=True)
class RunCase:
    """The random inputs of one closed-loop run (V10), as fractions of their ranges.

    Reference: starts at ``start`` x L_S/2, steps at t = 0 to ``target`` x L_S/2 for
    ``t1`` of the run, then a sine of ``freq`` Hz whose amplitude is ``amp`` of what the
    stroke leaves. Plant: position ``dx0`` [m] off the start, velocity ``v0`` [m/s], chamber
    pressures at fractions ``pA``, ``pB`` of [P_atm + 5 kPa, P_s - 5 kPa], spools closed.
    Controller: previous input at fractions ``u0`` of each input's range.
    """

    start: float = 0.0
    target: float = 0.3
    amp: float = 0.5
    freq: float = 1.0
    t1: float = 0.4
    dx0: float = 0.0
    v0: float = 0.0
    pA: float = 0.5
    pB: float = 0.5
    u0: tuple = (0.5, 0.5, 0.5, 0.5, 0.5)

    @staticmethod
    def draw(rng: np.random.Generator) -> "RunCase":
        return RunCase(start=rng.uniform(-0.6, 0.6), target=rng.uniform(-0.8, 0.8), amp=rng.uniform(0, 1),
                       freq=rng.uniform(0.5, 4.0), t1=rng.uniform(0.2, 0.6), dx0=rng.uniform(-0.02, 0.02),
                       v0=rng.uniform(-0.3, 0.3), pA=rng.uniform(0, 1), pB=rng.uniform(0, 1),
                       u0=tuple(rng.uniform(0, 1, 5)))

    def scenario(self, p: Params, n_samples: int, Ts: float):
        from hpea_analysis.sim.scenarios import Scenario, Segment

        half = 0.5 * p.L_S
        target = self.target * half
        amp = self.amp * max(0.0, 0.93 * half - abs(target))
        T = n_samples * Ts
        t1 = self.t1 * T
        return Scenario((Segment("step", t1, to=target),
                         Segment("sine", T - t1 + Ts, amplitude=amp, frequency=self.freq)),
                        self.start * half, "random", "V10 random reference")

    def x0(self, p: Params) -> tuple:
        half = 0.5 * p.L_S
        lo, hi = p.P_atm + 5e3, p.P_s - 5e3
        return (float(np.clip(self.start * half + self.dx0, -half, half)), float(self.v0),
                lo + self.pA * (hi - lo), lo + self.pB * (hi - lo), 0.0, 0.0, 0.0, 0.0)

    def u_prev(self, settings) -> np.ndarray:
        lo, hi = np.asarray(settings.u_min, float), np.asarray(settings.u_max, float)
        return lo + np.asarray(self.u0[:lo.size], float) * (hi - lo)


def run_case(name: str, pp: Params, case: RunCase, n_samples: int, ctrl=None, faults=None,
             settings=None):
    """One closed loop (V10): MPC ``name`` on plant parameters ``pp`` from ``case``.

    ``ctrl`` (built for ``pp``) is reused when given (reset with the case's previous input);
    otherwise one is built, with ``faults`` injected when given. Returns
    ``(result, recorder, controller)``.
    """
    from hpea_analysis.sim.loop import SimOptions, run

    if ctrl is None:
        store: list = []
        kw = {"session_factory": fault_factory(faults, store)} if faults else {}
        ctrl = _build(name, pp, settings=settings, **kw)
    u_prev = case.u_prev(ctrl.settings)
    rec = _Recorder(ctrl, u_prev=u_prev)
    T = n_samples * ctrl.Ts
    r = run(rec, case.scenario(pp, n_samples, ctrl.Ts), pp, SimOptions(x0=case.x0(pp), duration=T))
    return r, rec, ctrl


def random_run(rng: np.random.Generator, name: str, p: Params, n_samples: int, faults=None,
               perturb: bool = True):
    """:func:`run_case` with perturbed plant parameters (:func:`perturbed_params`) and a
    random :class:`RunCase`. Returns ``(result, recorder, controller, plant_params)``."""
    pp = perturbed_params(rng, p) if perturb else p
    settings = nominal_model_settings(name, p, pp) if perturb else None
    r, rec, ctrl = run_case(name, pp, RunCase.draw(rng), n_samples, faults=faults, settings=settings)
    return r, rec, ctrl, pp


def closed_loop_figures(r, rec, ctrl, pp) -> dict[str, Any]:
    """V6-V10 figures of one closed-loop run: usable inputs, bounds, rates, certificates."""
    lo, hi = rec.command_space.lower, rec.command_space.upper
    app = np.asarray(r.cmd_applied, float)
    usable = np.all(np.isfinite(app), axis=1) & np.all(app >= lo, axis=1) & np.all(app <= hi, axis=1)
    plant_ok = (np.all(np.isfinite(r.u_v)) and np.all(r.u_v >= 0.0) and np.all(r.u_v <= 1.0)
                and np.all(np.abs(r.F_e) <= pp.F_e_max))
    solved = [i for i in rec.log if i[0] == "solved"]
    kkt = max((float(i[2].get("kkt_max_rel", math.nan)) for i in solved), default=0.0)
    qpbv = max((float(i[2].get("max_bound_violation", math.nan)) for i in solved), default=0.0)
    cmd = np.asarray(r.cmd, float)
    s = ctrl.settings
    cmd_excess = float(max(np.max((cmd - np.asarray(s.u_max)) / np.asarray(s.input_scale)),
                           np.max((np.asarray(s.u_min) - cmd) / np.asarray(s.input_scale)), 0.0))
    c = r.counters
    # (19) against the controller's own previous input before the first sample (u_init or the
    # reset value; the closed loop's counter compares the first command with its initial zero
    # command instead)
    rate_ex, rate_n = 0.0, 0
    if s.du_min is not None and len(app):
        u0 = np.asarray(s.u_init if rec.u_prev is None else rec.u_prev, float)
        d = np.diff(np.vstack([u0[None, :], app]), axis=0)
        ex = np.maximum(np.max(d - np.asarray(s.du_max, float), axis=1),
                        np.max(np.asarray(s.du_min, float) - d, axis=1))
        rate_ex = float(max(np.max(ex), 0.0))
        rate_n = int(np.sum(ex > RATE_TOL))
    return {
        "completed": bool(r.completed), "samples": int(len(app)),
        "unusable_samples": int(np.sum(~usable)) + c["loop_holds"] + c["bound_violations"],
        "applied_out_of_bounds": int(c["applied_out_of_bounds"]) + (0 if plant_ok else 1),
        "max_rate_excess_N": rate_ex, "rate_violations": rate_n,
        "loop_rate_excess_N": float(c["max_rate_excess"]),
        "solver_failures": int(c["solver_failures"]), "fallbacks": int(c["fallbacks"]),
        "max_kkt_rel": kkt, "max_qp_bound_violation": qpbv, "max_command_excess_scaled": cmd_excess,
    }


def measure_qp_properties(p: Params = TABLE1, quick: bool = True, seed: int = 6) -> list[CheckResult]:
    """V6-V10 over seeded draws: QP certificates and bounds at random samples of the envelope,
    exactness of the soft state bounds, and random closed-loop runs (with a short burst of
    injected solver failures in one run per MPC, so fallbacks are included in V7/V8).

    * V6: largest scaled KKT residual (our own certificate) over every solve;
    * V7: largest QP excess beyond an input bound (fractions of the scale) over every solve;
      applied inputs beyond a bound (count, must be 0);
    * V8: largest excess of an MPC2 input change beyond (19) [N], QP plans and applied inputs;
    * V9: largest slack where the hard QP is feasible (decided by an LP), MPC1 and MPC3 with
      soft bounds on its position and force;
    * V10: samples without a usable input; conflicting settings accepted at build.
    """
    from hpea_analysis.control.mpc import MPCSettingsError

    rng = np.random.default_rng(seed)
    n_qp = 40 if quick else 300
    n_runs = 2 if quick else 12
    n_samples = 30 if quick else 300
    det: dict[str, Any] = {"qp_samples_per_mpc": n_qp, "runs_per_mpc": n_runs + 1,
                           "samples_per_run": n_samples}
    kkt_w, bound_w, rate_w, slack_w = 0.0, 0.0, 0.0, 0.0
    qp_failures, applied_bad, unusable, runs_bad = 0, 0, 0, 0
    v9 = {"feasible": 0, "infeasible": 0, "no_verdict": 0, "hard_not_solved": 0, "soft_not_solved": 0}
    cl_failures, cl_fallbacks = 0, 0
    for name in MPC_NAMES:
        m = _build(name, p)
        for i in range(n_qp):
            obs, u_prev = draw_sample(rng, m, p, near_bounds=(i % 4 == 3))
            x, r, up = _model_data(m, obs, u_prev)
            sol = m.solve_qp(x, r, up)
            if not sol.ok:
                qp_failures += 1
                continue
            kkt_w = max(kkt_w, sol.qp.kkt_max_rel)
            ex_u, ex_d = plan_excess(m, sol, u_prev)
            bound_w = max(bound_w, ex_u, sol.qp.max_bound_violation)
            rate_w = max(rate_w, ex_d)
        # closed loop: random runs, plus one with injected failures (fallbacks)
        for j in range(n_runs + 1):
            faults = {5: "numerics", 6: "numerics", 12: "exception"} if j == n_runs else None
            r, rec, ctrl, pp = random_run(rng, name, p, n_samples, faults=faults)
            f = closed_loop_figures(r, rec, ctrl, pp)
            kkt_w = max(kkt_w, f["max_kkt_rel"])
            bound_w = max(bound_w, f["max_qp_bound_violation"], f["max_command_excess_scaled"])
            rate_w = max(rate_w, f["max_rate_excess_N"])
            applied_bad += f["applied_out_of_bounds"]
            unusable += f["unusable_samples"]
            runs_bad += int(not f["completed"])
            if faults is None:
                cl_failures += f["solver_failures"]
            cl_fallbacks += f["fallbacks"]
    # V9: soft bounds exact where the hard problem is feasible
    v9_ctrls = {"mpc1": _build("mpc1", p), "mpc3_soft": _build("mpc3", p, soft_state_bounds=True)}
    plan_diff = 0.0
    for label, m in v9_ctrls.items():
        known = [(_observation(p, c["x_p"], c["v"], c["P_A"], c["P_B"], np.full(m.horizon + 1, c["x_p"])),
                  np.asarray(m.settings.u_init, float)) for c in V9_COUNTEREXAMPLES if c["mpc"] == label]
        for i in range(n_qp + len(known)):
            obs, u_prev = known[i] if i < len(known) else draw_sample(rng, m, p, near_bounds=(i % 2 == 1))
            x, r, up = _model_data(m, obs, u_prev)
            feas = hard_qp_feasible(m, x, r, up)
            if feas is None:
                v9["no_verdict"] += 1
                continue
            if not feas:
                v9["infeasible"] += 1
                continue
            v9["feasible"] += 1
            soft = m.solve_qp(x, r, up)
            hard = m.solve_hard_qp(x, r, up)
            if not soft.ok:
                v9["soft_not_solved"] += 1
                continue
            slack_w = max(slack_w, soft.slack_max)
            if not hard.ok:
                v9["hard_not_solved"] += 1
                continue
            plan_diff = max(plan_diff, float(np.max(np.abs(soft.u_plan - hard.u_plan) / m.qp.scale)))
    # V10: conflicting settings must be rejected when the controller is built
    accepted = [label for label, name, kw in conflicting_settings(p)
                if not _rejected(lambda: _build(name, p, **kw), MPCSettingsError)]
    det.update({"qp_failures": qp_failures, "closed_loop_solver_failures": cl_failures,
                "closed_loop_fallbacks_incl_injected": cl_fallbacks, "runs_not_completed": runs_bad,
                "applied_out_of_bounds": applied_bad, "unusable_samples": unusable, "v9": v9,
                "v9_soft_vs_hard_plan_diff_scaled": plan_diff,
                "conflicting_settings_tried": len(conflicting_settings(p)),
                "conflicting_settings_accepted": accepted})
    t = REGISTRY_BY_ID
    return [
        CheckResult("V6", "QP certificate: largest scaled KKT residual (own code), every solve",
                    kkt_w, "<= 1e-6 (scaled) on every solve", kkt_w <= KKT_TOL and qp_failures == 0,
                    t["V6"].tests[0], details=det),
        CheckResult("V7", "input bounds: largest QP excess (fraction of scale); applied beyond: "
                    f"{applied_bad}", bound_w, "QP: <= 1e-6 beyond; applied: never beyond",
                    bound_w <= BOUND_TOL and applied_bad == 0, t["V7"].tests[0],
                    details={"applied_out_of_bounds": applied_bad}),
        CheckResult("V8", "MPC2 rate bounds (19): largest excess of a planned or applied change [N]",
                    rate_w, "within Delta-u bounds + 1e-6", rate_w <= RATE_TOL, t["V8"].tests[0]),
        CheckResult("V9", "soft state bounds exact: largest slack where the hard QP is feasible",
                    slack_w, "slack <= 1e-6",
                    slack_w <= SLACK_TOL and v9["feasible"] > 0 and v9["soft_not_solved"] == 0
                    and v9["hard_not_solved"] == 0, t["V9"].tests[0], details=v9),
        CheckResult("V10", "closed loop: samples without a usable input + conflicting settings accepted",
                    unusable + len(accepted) + runs_bad,
                    "every sample returns a usable input; conflicting settings rejected when the "
                    "controller is built", unusable == 0 and not accepted and runs_bad == 0,
                    t["V10"].tests[0], details=det),
    ]


#: Samples found by the V9 measurement and the property tests where the hard QP is feasible
#: (scipy HiGHS) yet the soft QP's slack is not zero: near an end stop, moving towards it,
#: the hard QP's x_p-row multipliers (3.25e9) exceed MPC1's slack penalty (1e9). Reference
#: x_d = x_p over the horizon, previous input u_init.
V9_COUNTEREXAMPLES = (
    {"mpc": "mpc1", "x_p": 0.146, "v": 0.16, "P_A": 404000.0, "P_B": 404000.0},
)


def _rejected(fn, exc_type) -> bool:
    try:
        fn()
    except exc_type:
        return True
    return False


def conflicting_settings(p: Params = TABLE1) -> list[tuple[str, str, dict]]:
    """MPC settings that conflict (each must raise MPCSettingsError at build): (label, MPC, kw)."""
    Fe = p.F_e_max
    return [
        ("mpc2 du_min >= 0", "mpc2", {"du_min": (0.0, -60.0)}),
        ("mpc2 du_max <= 0", "mpc2", {"du_max": (30.0, -1.0)}),
        ("mpc2 du_min without du_max", "mpc2", {"du_max": None}),
        ("mpc3 rate bounds of the wrong length", "mpc3", {"du_min": (-30.0,), "du_max": (30.0,)}),
        ("mpc1 u_min >= u_max", "mpc1", {"u_min": (1.0, 0.0, 0.0, 0.0, -Fe)}),
        ("mpc2 u_init outside the bounds", "mpc2", {"u_init": (0.0, 2 * Fe)}),
        ("mpc1 u_init outside the bounds", "mpc1", {"u_init": (-0.5, 0.0, 0.0, 0.0, 0.0)}),
        ("mpc1 x_min > x_max", "mpc1", {"x_min": (p.P_s, p.P_atm, -0.15, -math.inf),
                                         "x_max": (p.P_atm, p.P_s, 0.15, math.inf)}),
        ("mpc2 N_p = 0", "mpc2", {"N_p": 0}),
        ("mpc3 N_p = 2.5", "mpc3", {"N_p": 2.5}),
        ("mpc2 negative R1", "mpc2", {"R1": (-0.1, 0.5)}),
        ("mpc3 NaN in Q", "mpc3", {"Q": (math.nan,)}),
        ("mpc1 Hessian singular (R1 = R2 = 0)", "mpc1", {"R1": (0.0,) * 5, "R2": (0.0,) * 5}),
        ("mpc2 zero time budget", "mpc2", {"time_budget_s": 0.0}),
        ("mpc1 zero slack penalty", "mpc1", {"slack_penalty": 0.0}),
        ("mpc2 unknown setting", "mpc2", {"horizon_length": 15}),
        ("mpc3 max_iter = 0", "mpc3", {"max_iter": 0}),
        ("mpc2 negative input scale", "mpc2", {"input_scale": (-1.0, Fe)}),
        ("mpc1 zero KKT tolerance", "mpc1", {"kkt_tol": 0.0}),
        # beyond the actuator: the closed loop would clip every command at the bound
        ("mpc2 F_e bound beyond F_e_max", "mpc2", {"u_max": (p.F_p_max, Fe + 1.0), "u_init": (0.0, 1.0)}),
        ("mpc1 valve bound beyond 1", "mpc1", {"u_max": (1.2, 1.0, 1.0, 1.0, Fe)}),
    ]


def _fault_run(name: str, p: Params, faults: dict[int, str], n_samples: int = 30, delay_s: float = 0.0,
               **settings):
    """MPC ``name`` on a short fixed reference with ``faults`` injected (by solve index)."""
    from hpea_analysis.sim.scenarios import Scenario, Segment
    from hpea_analysis.sim.loop import SimOptions, run

    store: list = []
    ctrl = _build(name, p, session_factory=fault_factory(faults, store, delay_s), **settings)
    rec = _Recorder(ctrl)
    T = n_samples * ctrl.Ts
    sc = Scenario((Segment("step", 0.4 * T, to=0.02), Segment("sine", 0.6 * T + ctrl.Ts, amplitude=0.015,
                                                               frequency=2.0)), 0.0, "faults")
    r = run(rec, sc, p, SimOptions(duration=T))
    return r, rec, ctrl, store


def check_fault_run(r, rec, ctrl, p: Params, fault_samples: Iterable[int], expected: str | None,
                    recover_after: int | None = None) -> list[str]:
    """Problems of a fault-injected run (empty when V19 holds): at every faulty sample the
    status is ``expected`` and a fallback is taken; every applied input is finite and within
    the input (and MPC2 rate) bounds; the failures are counted by the closed loop and the
    controller; after ``recover_after`` every sample is solved again."""
    bad = []
    fs = sorted(set(fault_samples))
    lo, hi = rec.command_space.lower, rec.command_space.upper
    app = np.asarray(r.cmd_applied, float)
    for j in fs:
        st, fb, _ = rec.log[j]
        if expected is not None and st != expected:
            bad.append(f"sample {j}: status {st!r}, expected {expected!r}")
        if not fb:
            bad.append(f"sample {j}: no fallback taken")
    if not np.all(np.isfinite(app)):
        bad.append("non-finite applied input")
    elif np.any(app < lo) or np.any(app > hi):
        bad.append("applied input beyond its bounds")
    f = closed_loop_figures(r, rec, ctrl, p)
    if f["rate_violations"]:
        bad.append(f"rate bound exceeded by {f['max_rate_excess_N']:.3g} N")
    if r.counters["applied_out_of_bounds"] or r.counters["nonfinite_commands"] or r.counters["loop_holds"]:
        bad.append(f"closed loop counters {r.counters}")
    if r.counters["solver_failures"] != len(fs):
        bad.append(f"solver_failures = {r.counters['solver_failures']}, injected {len(fs)}")
    if r.counters["fallbacks"] != len(fs):
        bad.append(f"fallbacks = {r.counters['fallbacks']}, injected {len(fs)}")
    n_ctrl_fail = sum(ctrl.counters["failures"].values())
    if n_ctrl_fail != len(fs):
        bad.append(f"controller counted {n_ctrl_fail} failures, injected {len(fs)}")
    if recover_after is not None:
        later = [j for j in range(recover_after, len(rec.log)) if rec.log[j][0] != "solved"]
        if later:
            bad.append(f"not recovered: samples {later[:5]} not solved")
    return bad


def measure_faults(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V19: injected solver faults in closed-loop runs of each MPC.

    Per MPC and fault kind (:data:`FAULT_KINDS`): a burst of three faulty samples (the
    fallback shifts the previous plan), a persistent fault longer than the horizon (shift,
    then hold), both followed by recovery; the real PIQP with ``max_iter = 1`` (every sample
    fails, every sample holds); and a solve slowed past the sample period (the budget overrun
    is detected and counted). ``quick``: the fault kinds on MPC2 only. The figure is the
    number of cases with a problem.
    """
    det: dict[str, Any] = {}
    problems: dict[str, list] = {}
    n_cases = 0
    for name in MPC_NAMES:
        # quick: every fault kind on MPC2 (the rate-bounded one), the other cases on all three
        kinds = FAULT_KINDS if (name == "mpc2" or not quick) else {}
        for kind, status in kinds.items():
            burst = [8, 9, 10]
            r, rec, ctrl, store = _fault_run(name, p, {j: kind for j in burst})
            n_cases += 1
            bad = check_fault_run(r, rec, ctrl, p, burst, status, recover_after=11)
            fbs = [rec.log[j][1] for j in burst]
            if fbs != ["shifted_plan"] * 3:
                bad.append(f"burst fallbacks {fbs}, expected the shifted plan")
            if bad:
                problems[f"{name}/{kind}"] = bad
        # persistent: longer than the plan
        N = _build(name, p).horizon
        fs = list(range(5, 5 + N + 3))
        r, rec, ctrl, store = _fault_run(name, p, {j: "numerics" for j in fs}, n_samples=5 + N + 10)
        n_cases += 1
        bad = check_fault_run(r, rec, ctrl, p, fs, "numerics", recover_after=fs[-1] + 1)
        fbs = [rec.log[j][1] for j in fs]
        want = ["shifted_plan"] * (N - 1) + ["hold"] * (len(fs) - N + 1)
        if fbs != want:
            bad.append(f"persistent fallbacks {fbs}, expected {N - 1} shifts then holds")
        if bad:
            problems[f"{name}/persistent"] = bad
        # real PIQP iteration limit through the settings
        r, rec, ctrl, store = _fault_run(name, p, {}, n_samples=12, max_iter=1)
        n_cases += 1
        bad = check_fault_run(r, rec, ctrl, p, range(len(rec.log)), "max_iter_reached")
        held = np.asarray(r.cmd_applied, float)
        if not np.allclose(held, np.asarray(ctrl.settings.u_init, float)[None, :], rtol=0, atol=0):
            bad.append("max_iter=1: the held input is not the initial input")
        if bad:
            problems[f"{name}/max_iter=1"] = bad
        # time budget: one solve slowed past the sample period
        Ts = _build(name, p).Ts
        r, rec, ctrl, store = _fault_run(name, p, {4: "slow"}, n_samples=10, delay_s=1.5 * Ts)
        n_cases += 1
        over = np.asarray(r.calc_ns) > ctrl.Ts * 1e9
        bad = []
        if not over[4]:
            bad.append("slow sample 4 not over the period")
        if r.counters["budget_overruns"] != int(np.sum(over)):
            bad.append(f"budget_overruns {r.counters['budget_overruns']} != {int(np.sum(over))} samples over Ts")
        if not rec.log[4][2].get("overrun"):
            bad.append("the controller did not flag its overrun")
        if ctrl.counters["overruns"] < 1:
            bad.append("the controller did not count its overrun")
        if rec.log[4][0] != "solved":
            bad.append("the slow answer was not used")
        if bad:
            problems[f"{name}/slow"] = bad
        det[f"{name}_overrun_detected"] = bool(over[4])
    det["cases"] = n_cases
    det["problems"] = problems
    det["fault_kinds"] = dict(FAULT_KINDS)
    fig = len(problems)
    return [CheckResult("V19", f"injected solver faults ({n_cases} cases): cases with a problem", fig,
                        "fallback in the same sample; applied input finite and in bounds; counted "
                        "and reported", fig == 0, ", ".join(REGISTRY_BY_ID["V19"].tests), details=det)]


_OBS_ARRAYS = ("x_d", "v_d", "a_d")
_OBS_FIELDS = ("x_p", "v", "P_A", "P_B", "F_p") + _OBS_ARRAYS


def _bad_observation(obs, fld: str, value: float, index: int | None):
    if index is None:
        return dataclasses.replace(obs, **{fld: value})
    a = np.array(getattr(obs, fld), dtype=float)
    a[index] = value
    return dataclasses.replace(obs, **{fld: a})


def measure_nonfinite(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V20: NaN, +inf and -inf in measurements, references and parameters.

    * **Measurements** (every :class:`~hpea_analysis.control.base.Observation` field; the
      previews at their first and second sample): each MPC runs on a :class:`SpySession`. A
      non-finite value the controller uses must give status ``"nonfinite_observation"``, a
      fallback with a finite input within bounds, no solver call in that sample, and a solved
      next sample; a field the controller does not use is ignored (listed). The linear
      controller raises ``ValueError`` naming the non-finite command (a clear error), or
      ignores an unused field. The PI loop and the plant raise ``ValueError``; a guarded QP
      rejects NaN data (``QPDataError``) without calling the solver.
    * **References**: segments, scenarios, sampled references, tabulated references and CSV
      cells raise :class:`~hpea_analysis.sim.scenarios.ScenarioError` naming the field or line,
      and the closed loop never calls the controller.
    * **Parameters**: every numeric field raises :class:`ParameterError` naming the field.

    The figure is the number of cases with a problem.
    """
    from hpea_analysis.control.linear_pd import LinearPD
    from hpea_analysis.control.pressure import PressureController
    from hpea_analysis.control.qp import GuardedQP, QPDataError, QPProblem
    from hpea_analysis.model.linear import operating_point
    from hpea_analysis.model.plant import Plant, equilibrium_state
    from hpea_analysis.sim.scenarios import Reference, Scenario, ScenarioError, Segment, TabulatedReference
    from hpea_analysis.sim.loop import run

    bad_vals = (math.nan, math.inf, -math.inf)
    problems: list[str] = []
    ignored: dict[str, list] = {}
    counts = {"measurement": 0, "reference": 0, "parameter": 0, "loop_and_solver": 0}
    op = operating_point(p)
    # ---- measurements, MPCs
    for name in MPC_NAMES:
        store: list = []
        m = _build(name, p, session_factory=spy_factory(store))
        spy = store[0]
        base = _observation(p, 0.01, 0.05, op.P_A, op.P_B, np.full(m.horizon + 1, 0.02))
        ign = set()
        for fld in _OBS_FIELDS:
            for idx in ((0, 1) if fld in _OBS_ARRAYS else (None,)):
                for bv in bad_vals:
                    counts["measurement"] += 1
                    m.reset()
                    m.step(base)
                    n0, nf0 = spy.calls["solve"], len(spy.nonfinite_calls)
                    cmd = m.step(_bad_observation(base, fld, bv, idx))
                    reached = spy.calls["solve"] - n0
                    where = f"{name} {fld}{'' if idx is None else f'[{idx}]'} = {bv}"
                    u = np.asarray(cmd.u, float) - np.asarray(m.model.u_op, float)
                    in_bounds = bool(np.all(np.isfinite(u)) and np.all(u >= m._ul) and np.all(u <= m._uh))
                    if len(spy.nonfinite_calls) != nf0:
                        problems.append(f"{where}: non-finite data reached the solver")
                    elif cmd.status == "nonfinite_observation":
                        if reached or not cmd.fallback or not in_bounds:
                            problems.append(f"{where}: solver calls {reached}, fallback {cmd.fallback!r}, "
                                            f"input in bounds {in_bounds}")
                    elif cmd.status == "solved" and in_bounds:
                        ign.add(f"{fld}{'' if idx is None else f'[{idx}]'}")
                    else:
                        problems.append(f"{where}: status {cmd.status!r}, input in bounds {in_bounds}")
                    if m.step(base).status != "solved":
                        problems.append(f"{where}: the next finite sample was not solved")
        ignored[name] = sorted(ign)
    # ---- measurements, linear controller
    lin = LinearPD(p)
    base = _observation(p, 0.01, 0.05, op.P_A, op.P_B, np.full(2, 0.02))
    ign = set()
    for fld in _OBS_FIELDS:
        for idx in ((0, 1) if fld in _OBS_ARRAYS else (None,)):
            for bv in bad_vals:
                counts["measurement"] += 1
                label = f"{fld}{'' if idx is None else f'[{idx}]'}"
                try:
                    cmd = lin.step(_bad_observation(base, fld, bv, idx))
                except ValueError as exc:
                    if "non-finite" not in str(exc):
                        problems.append(f"linear {label} = {bv}: unclear error {exc}")
                    continue
                if np.all(np.isfinite(cmd.u)):
                    ign.add(label)
                else:
                    problems.append(f"linear {label} = {bv}: non-finite command {cmd.u}")
    ignored["linear"] = sorted(ign)
    # ---- PI loop, plant, guarded QP
    pc = PressureController(p)
    for i in range(3):
        for bv in bad_vals:
            counts["loop_and_solver"] += 1
            args = [0.0, op.P_A, op.P_B]
            args[i] = bv
            try:
                pc.step(*args)
                problems.append(f"PI loop accepted {args}")
            except ValueError as exc:
                if "non-finite" not in str(exc):
                    problems.append(f"PI loop: unclear error {exc}")
    plant = Plant(p)
    x0 = equilibrium_state(p)
    for which in ("state", "input"):
        for bv in bad_vals:
            counts["loop_and_solver"] += 1
            x, u = x0.copy(), np.zeros(5)
            (x if which == "state" else u)[2 if which == "state" else 4] = bv
            try:
                plant.advance(x, u)
                problems.append(f"plant accepted a non-finite {which}")
            except ValueError:
                pass
    store = []
    prob = QPProblem(P=np.eye(2), c=np.zeros(2), x_l=np.zeros(2), x_u=np.ones(2))
    g = GuardedQP(prob, session_factory=spy_factory(store))
    for vec in ("c", "x_l", "x_u"):
        for bv in bad_vals:
            if vec == "x_l" and bv == -math.inf or vec == "x_u" and bv == math.inf:
                continue  # a missing bound, not bad data
            counts["loop_and_solver"] += 1
            n0 = store[0].calls["solve"]
            try:
                g.update(**{vec: np.array([bv, 0.5])})
                problems.append(f"guarded QP accepted {vec} = {bv}")
            except QPDataError:
                pass
            sol = g.solve()
            if sol.status != "rejected_data" or store[0].calls["solve"] != n0:
                problems.append(f"guarded QP solved after rejecting {vec} = {bv}")
            g.update(c=np.zeros(2), x_l=np.zeros(2), x_u=np.ones(2))
    if store[0].nonfinite_calls:
        problems.append(f"guarded QP passed non-finite data: {store[0].nonfinite_calls}")
    # ---- references

    class _NeverCalled:
        name, Ts, kind, horizon = "never", LinearPDSettings().Ts, "force", 0

        def reset(self):
            pass

        def step(self, obs):  # pragma: no cover - reaching it is the failure
            raise AssertionError("controller called with a non-finite reference")

    def expect(fn, needle, what):
        counts["reference"] += 1
        try:
            fn()
            problems.append(f"{what}: accepted")
        except ScenarioError as exc:
            if needle not in str(exc):
                problems.append(f"{what}: message {exc!s} lacks {needle!r}")
        except AssertionError as exc:
            problems.append(f"{what}: {exc}")

    for bv in bad_vals:
        for fld in ("duration", "to", "amplitude", "frequency"):
            kind = "sine" if fld in ("amplitude", "frequency") else "step"
            kw = {"duration": 1.0, "frequency": 1.0} if kind == "sine" else {"duration": 1.0}
            kw[fld] = bv
            expect(lambda kind=kind, kw=kw: Segment(kind, **kw), fld, f"Segment {fld} = {bv}")
        expect(lambda: Scenario((Segment("hold", 1.0),), start=bv), "start", f"Scenario start = {bv}")
        for fld in ("x_d", "v_d", "a_d"):
            arrs = {k: np.zeros(3) for k in ("x_d", "v_d", "a_d")}
            arrs[fld][1] = bv
            expect(lambda arrs=arrs: Reference(p.dt_plant, segment=np.zeros(3, np.int64), labels=("a",),
                                               **arrs), fld, f"Reference {fld}[1] = {bv}")
        xd = np.array([0.0, bv, 0.0])
        tab = TabulatedReference(np.array([0.0, 0.1, 0.2]), xd)
        expect(lambda tab=tab: tab.reference(p.dt_plant), "x_d", f"TabulatedReference x_d = {bv}")
        expect(lambda tab=tab: run(_NeverCalled(), tab, p), "x_d", f"simulate with x_d = {bv}")
    with tempfile.TemporaryDirectory() as d:
        for mu in reference_csv_mutations():
            if mu.name.split(" = ")[-1].strip("'") not in ("nan", "inf", "-inf"):
                continue
            counts["reference"] += 1
            path = write_mutation(mu, Path(d))
            try:
                load_mutation(mu, path, p)
                problems.append(f"CSV {mu.name}: accepted")
            except ScenarioError as exc:
                if not all(n in str(exc) for n in mu.needles):
                    problems.append(f"CSV {mu.name}: message {exc!s} lacks {mu.needles}")
    # ---- parameters
    from hpea_analysis.params import params_from_mapping

    for f in fields(p):
        v = getattr(p, f.name)
        if isinstance(v, str) or isinstance(v, int) and not isinstance(v, bool) and f.metadata["kind"] == "positive-int":
            continue
        for bv in bad_vals:
            counts["parameter"] += 1
            val = tuple(bv for _ in v) if isinstance(v, tuple) else bv
            for fn in (lambda: p.replace(**{f.name: val}), lambda: params_from_mapping({f.name: list(val) if isinstance(val, tuple) else val}, p)):
                try:
                    fn()
                    problems.append(f"parameter {f.name} = {bv}: accepted")
                except ParameterError as exc:
                    if f.name not in str(exc):
                        problems.append(f"parameter {f.name} = {bv}: message {exc!s} lacks the field")
    fig = len(problems)
    det = {"cases": counts, "problems": problems[:50], "n_problems": fig,
           "ignored_fields": ignored,
           "safe_action": "MPC: status 'nonfinite_observation', the previous plan shifted (else the "
                          "previous input held), no solver call; linear law, PI loop, plant: ValueError; "
                          "references and parameters: rejected when read (ScenarioError/ParameterError)"}
    return [CheckResult("V20", f"non-finite data ({sum(counts.values())} cases): cases with a problem", fig,
                        "never reaches the solver; clear error or documented safe action", fig == 0,
                        ", ".join(REGISTRY_BY_ID["V20"].tests), details=det)]


def measure_invalid_inputs(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V21: every mutation of a parameter file, a scenario file and a reference CSV
    (:func:`parameter_mutations`, :func:`scenario_mutations`, :func:`reference_csv_mutations`)
    through ``hpea simulate``: exit 2, one ``hpea: error:`` line naming the field and the value
    (or the line), no traceback, no output file. The figure is the number of mutations that
    fail any of these."""
    muts = parameter_mutations(p) + scenario_mutations() + reference_csv_mutations()
    failed: list[str] = []
    with tempfile.TemporaryDirectory() as d:
        for m in muts:
            ok, err = cli_rejects(m, Path(d))
            if not ok:
                failed.append(f"{m.target}: {m.name}: {err[:200]}")
    by = {t: sum(m.target == t for m in muts) for t in ("params", "scenario", "csv")}
    fig = len(failed)
    return [CheckResult("V21", f"invalid input files ({len(muts)} mutations via hpea simulate): not "
                        "rejected as required", fig,
                        "error naming the field and value, CLI exit 2, no traceback, before any simulation",
                        fig == 0, ", ".join(REGISTRY_BY_ID["V21"].tests),
                        details={"mutations": by, "failed": failed[:50]})]


#: V11 threshold: relative error of a Jacobian element against central differences.
JAC_RTOL = 1e-5


def jacobian_errors(p: Params, x, u, F_f: float, p_model: Params | None = None) -> tuple[float, float]:
    """Largest relative error of the symbolic Jacobians A = df/dx, B = df/du of the plant
    (:func:`hpea_analysis.model.linear.plant_jacobian`, friction given) against central finite
    differences of the numeric plant :meth:`~hpea_analysis.model.plant.Plant.rhs` (V11).

    Steps ``h_j = 1e-6 max(|x_j|, s_j)`` with the scale ``s_j`` of each variable (stroke,
    1 m/s, P_s, 1 for the spools and valves, F_e_max). An element's error is divided by
    ``max(|J_ij|, 1e-8 max_j |J_ij|)`` (its row's scale: an element that is zero by the
    structure of the model must be zero to that precision). ``p_model`` (default ``p``) gives
    the Jacobian's parameters (a different set shows the check can fail).
    """
    from hpea_analysis.model.linear import plant_jacobian
    from hpea_analysis.model.plant import Plant

    plant = Plant(p)
    J = plant_jacobian(p if p_model is None else p_model, x, u, friction="given", F_f=F_f)
    xs = np.array([p.L_S, 1.0, p.P_s, p.P_s, 1, 1, 1, 1], dtype=float)
    us = np.array([1, 1, 1, 1, p.F_e_max], dtype=float)
    out = []
    for M, v0, sc, is_x in ((J.A, np.asarray(x, float), xs, True), (J.B, np.asarray(u, float), us, False)):
        FD = np.zeros_like(M)
        for j in range(v0.size):
            h = 1e-6 * max(abs(v0[j]), sc[j])
            vp, vm = v0.copy(), v0.copy()
            vp[j] += h
            vm[j] -= h
            fp = plant.rhs(vp, u, F_f) if is_x else plant.rhs(x, vp, F_f)
            fm = plant.rhs(vm, u, F_f) if is_x else plant.rhs(x, vm, F_f)
            FD[:, j] = (fp - fm) / (2 * h)
        Jall = np.hstack([J.A, J.B])
        row = np.max(np.abs(Jall), axis=1, keepdims=True)
        den = np.maximum(np.abs(M), 1e-8 * np.maximum(row, 1e-300))
        out.append(float(np.max(np.abs(M - FD) / den)))
    return out[0], out[1]


def draw_jacobian_point(rng: np.random.Generator, p: Params):
    """A plant state and input away from the kinks of (2), (6), (7): moving load (|v| >= 0.05
    m/s), spools in [0.1, 0.9], chamber pressures in [1.15 P_atm, 0.9 P_s] with each pressure
    ratio of (6) at least 3 % away from P_cr and from 1, and a friction force."""
    Pcr = p.P_cr
    while True:
        PA, PB = rng.uniform(1.15 * p.P_atm, 0.9 * p.P_s, 2)
        ratios = [PA / p.P_s, p.P_atm / PA, PB / p.P_s, p.P_atm / PB]
        if all(abs(r - Pcr) > 0.03 and abs(r - 1) > 0.03 for r in ratios):
            break
    v = rng.choice([-1, 1]) * rng.uniform(0.05, 0.8)
    x = np.array([rng.uniform(-0.12, 0.12), v, PA, PB, *rng.uniform(0.1, 0.9, 4)])
    u = np.array([*rng.uniform(0.0, 1.0, 4), rng.uniform(-p.F_e_max, p.F_e_max)])
    return x, u, float(-np.sign(v) * p.F_kf - p.C_v * v)


def measure_jacobians(p: Params = TABLE1, quick: bool = True, seed: int = 11) -> list[CheckResult]:
    """V11: symbolic Jacobians vs central differences at seeded points away from the kinks."""
    rng = np.random.default_rng(seed)
    n = 40 if quick else 400
    wa = wb = 0.0
    for _ in range(n):
        x, u, F = draw_jacobian_point(rng, p)
        ea, eb = jacobian_errors(p, x, u, F)
        wa, wb = max(wa, ea), max(wb, eb)
    fig = max(wa, wb)
    return [CheckResult("V11", f"plant Jacobians vs central differences ({n} points): largest relative error",
                        fig, "rel. error <= 1e-5", fig <= JAC_RTOL, ", ".join(REGISTRY_BY_ID["V11"].tests),
                        details={"points": n, "max_rel_error_A": wa, "max_rel_error_B": wb})]


def measure_golden(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V23: the four controllers on the golden scenario against ``hpea_analysis/data/golden/*.npz``
    (:func:`hpea_analysis.sim.loop.golden_compare`); integer counters must match exactly."""
    from hpea_analysis.params import params_hash
    from hpea_analysis.control.registry import CONTROLLER_NAMES
    from hpea_analysis.sim.golden import GOLDEN_DIR, golden_compare, golden_scenario
    from hpea_analysis.sim.loop import run

    spec = REGISTRY_BY_ID["V23"]
    if p != TABLE1:
        return [not_measured(spec, "the golden runs are stored for Table 1 parameters only")]
    det, worst, ok = {}, 0.0, True
    for name in CONTROLLER_NAMES:
        path = GOLDEN_DIR / f"{name}.npz"
        if not path.exists():
            return [not_measured(spec, f"{path.name} missing (make golden)")]
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data["meta"]))
        r = run(name, golden_scenario(), p)
        cmp = golden_compare(r, data)
        same_inputs = meta.get("params_hash") == params_hash(p)
        counters_equal = all(r.counters[k] == meta["counters"][k] for k in meta.get("counters", {})
                             if k in r.counters and isinstance(meta["counters"][k], int)
                             and k not in ("budget_overruns", "pi_budget_overruns"))
        passed = bool(cmp["passed"] and same_inputs and counters_equal)
        det[name] = {"worst_ratio": cmp["worst_ratio"], "passed": passed, "counters_equal": counters_equal}
        worst = max(worst, float(cmp["worst_ratio"]))
        ok &= passed
    return [CheckResult("V23", "golden runs: worst deviation / stored tolerance", worst,
                        "rtol from solver accuracy (ratio <= 1)", ok, spec.tests[0], details=det)]


def measure_plant(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V14-V17, V22 by :func:`hpea_analysis.analysis.plant_checks.all_plant_checks`."""
    from hpea_analysis.analysis import plant_checks as PC

    return list(PC.all_plant_checks(p))


def measure_real_time(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V18 (used when no report section measures it): per-sample wall-clock time of each
    controller in closed loop on the paper-like scenario, repeated until every controller has
    made at least 10,000 samples (``quick``: 200 samples, which cannot pass). Timing
    figure: it goes to ``figure_ms`` and ``timings.json``."""
    from hpea_analysis.sim.scenarios import Scenario, paper_scenario
    from hpea_analysis.control.registry import CONTROLLER_NAMES
    from hpea_analysis.sim.loop import SimOptions, run

    need = 200 if quick else 10_000  # quick cannot pass (fewer than 10,000 samples)
    sc = paper_scenario()
    det, worst_ratio, worst_ms, ok = {}, -1.0, math.nan, True
    for name in CONTROLLER_NAMES:
        Ts = default_settings_for(name).Ts
        reps = max(1, math.ceil(need * Ts / sc.duration))
        long = Scenario(sc.segments * reps, sc.start, f"{sc.name} x{reps}")
        r = run(name, long, p, SimOptions(duration=need * Ts))
        ms = np.asarray(r.calc_ns, dtype=float) / 1e6
        p99, mx = float(np.percentile(ms, 99)), float(np.max(ms))
        ratio = p99 / (0.5 * Ts * 1e3)
        good = bool(len(ms) >= 10_000 and p99 <= 0.5 * Ts * 1e3 and mx <= Ts * 1e3)
        det[name] = {"samples": int(len(ms)), "p99_ms": p99, "max_ms": mx, "mean_ms": float(ms.mean()),
                     "Ts_ms": Ts * 1e3, "passed": good}
        ok &= good
        if ratio > worst_ratio:
            worst_ratio, worst_ms = ratio, p99
    return [CheckResult("V18", "worst per-sample controller time, p99 [ms] (p99 / 0.5 Ts largest)",
                        worst_ms, "p99 <= 0.5 Ts, max <= Ts, per controller (>= 10,000 samples)", ok,
                        "none (wall clock: measured in the report only)", details=det)]


#: Measurer key -> function ``(params, quick) -> list[CheckResult]``.
MEASURERS: dict[str, Callable[..., list[CheckResult]]] = {
    "hessians": measure_hessians,
    "unconstrained_law": measure_unconstrained_law,
    "qp_properties": measure_qp_properties,
    "faults": measure_faults,
    "nonfinite": measure_nonfinite,
    "invalid_inputs": measure_invalid_inputs,
    "jacobians": measure_jacobians,
    "golden": measure_golden,
    "plant": measure_plant,
    "real_time": measure_real_time,
}


def _section_measurer(spec: str):
    """Run a report section builder (``section:module:function``) in a quick context and
    return its check records."""
    import importlib

    import matplotlib.pyplot as plt

    from hpea_analysis.report.render import Figure, ReportContext

    _, mod, fn = spec.split(":")

    def run(p: Params, quick: bool = True) -> list[CheckResult]:
        sec = getattr(importlib.import_module(mod), fn)(ReportContext(params=p, quick=quick))
        for b in sec.blocks:
            if isinstance(b, Figure):
                plt.close(b.fig)
        return list(sec.checks)
    return run


def _measurer(key: str):
    if key.startswith("section:"):
        return _section_measurer(key)
    return MEASURERS[key]


def run_measurers(p: Params, specs: Iterable[CheckSpec], quick: bool = True, progress=None
                  ) -> tuple[list[CheckResult], dict[str, float]]:
    """Run the measurers of ``specs`` (each once) and keep the records of those rows.

    A measurer that cannot run (a module not available, an exception) gives a failing
    ``"not measured: ..."`` record naming the error for each of its rows: the failure is shown,
    never dropped. Returns the records and the wall time of each measurer [s].
    """
    specs = [s for s in specs if s.measure]
    by_key: dict[str, list[CheckSpec]] = {}
    for s in specs:
        by_key.setdefault(s.measure, []).append(s)
    out: list[CheckResult] = []
    wall: dict[str, float] = {}
    for key, rows in by_key.items():
        ids = {s.id for s in rows}
        if progress is not None:
            progress.log(f"[verify] {key} ({', '.join(sorted(ids, key=lambda i: int(i[1:])))}) ...")
        t0 = time.perf_counter()
        try:
            got = _measurer(key)(p, quick)
        except Exception as exc:  # noqa: BLE001 -- shown as a failing row with the reason
            got = [not_measured(s, f"{key} failed: {type(exc).__name__}: {exc}") for s in rows]
        wall[f"{key.split(':')[-1]}_wall_s"] = round(time.perf_counter() - t0, 3)
        kept = [c for c in got if _row_of(c.id) in ids]
        for s in rows:
            if not any(_row_of(c.id) == s.id for c in kept):
                kept.append(not_measured(s, f"{key} returned no record for {s.id}"))
        out += kept
    return out, wall


def quick_checks(p: Params = TABLE1, progress=None) -> tuple[list[Row], dict[str, float]]:
    """What ``hpea verify`` measures: every row whose measurer is quick, with ``params``."""
    specs = [s for s in REGISTRY if s.quick]
    got, wall = run_measurers(p, specs, quick=True, progress=progress)
    quick_ids = {s.id for s in specs}
    rows = [r for r in assemble_rows([("verify", c) for c in got]) if r.spec.id in quick_ids]
    return rows, wall


# ============================================================================ hpea verify

def _verify_out(path) -> Path | None:
    """Where ``hpea verify --out`` writes: a ``.json`` file path (its folder must exist), or a
    folder (existing, or to be created in an existing parent) that receives ``verification.json``."""
    from hpea_analysis.cli import OutputPathError

    if path is None:
        return None
    path = Path(path)
    if path.is_dir():
        return path / "verification.json"
    if path.suffix == ".json":
        if not path.parent.is_dir():
            raise OutputPathError(f"--out {str(path)!r}: folder {str(path.parent)!r} does not exist")
        return path
    if path.exists():
        raise OutputPathError(f"--out {str(path)!r} is a file without the .json suffix")
    if not path.parent.is_dir():
        raise OutputPathError(f"--out {str(path)!r}: folder {str(path.parent)!r} does not exist")
    return path / "verification.json"


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=False, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".verification-", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def verify_document(rows: list[Row], p: Params) -> dict[str, Any]:
    """The JSON written by ``hpea verify --out``: the quick rows' records, and every other row
    listed as not run by ``hpea verify`` (``passed`` null)."""
    from hpea_analysis.params import params_hash

    recs = {r["id"]: r for r in records(rows)}
    for r in recs.values():
        r["run_by_verify"] = True
    for s in REGISTRY:
        if s.id not in recs:
            recs[s.id] = {"id": s.id, "what": s.check, "passed": None, "measured": False,
                          "figure": "not run by hpea verify (a report check)", "threshold": s.threshold,
                          "own_threshold": s.own_threshold, "test": list(s.tests), "source": "report",
                          "run_by_verify": False}
    ordered = [recs[s.id] for s in REGISTRY]
    run = [r for r in ordered if r["run_by_verify"]]
    return {"records": ordered, "params_hash": params_hash(p),
            "summary": {"run": len(run), "passed": sum(bool(r["passed"]) for r in run),
                        "failed": [r["id"] for r in run if not r["passed"]],
                        "not_run": [r["id"] for r in ordered if not r["run_by_verify"]]}}


def cli_verify(args) -> int:
    """``hpea verify [--params FILE] [--out PATH]``: run the quick checks, print the table,
    write ``verification.json``; exit 0 when every quick check passes, 1 otherwise.

    Bad parameters or an unusable ``--out`` raise :class:`HPEAInputError` (exit 2) before any
    check runs; the JSON is written atomically after all checks, so no partial file remains.
    """
    from hpea_analysis.report.render import Progress

    p = load_config(getattr(args, "params", None)).params
    out = _verify_out(getattr(args, "out", None))
    rows, wall = quick_checks(p, progress=Progress(False, stream=io.StringIO()))
    width = max(len(r.figure_text()) for r in rows)
    width = min(width, 48)
    print(f"{'id':<4} {'result':<6} {'figure':<{width}} threshold")
    for r in rows:
        fig = r.figure_text()
        fig = fig if len(fig) <= width else fig[:width - 3] + "..."
        print(f"{r.spec.id:<4} {'PASS' if r.passed else 'FAIL':<6} {fig:<{width}} {r.spec.threshold}")
    doc = verify_document(rows, p)
    sm = doc["summary"]
    print(f"hpea verify: {sm['passed']} of {sm['run']} quick checks pass"
          + (f"; failing: {', '.join(sm['failed'])}" if sm["failed"] else "")
          + f"; report-only rows: {', '.join(sm['not_run'])}" + f" ({sum(wall.values()):.1f} s)")
    if out is not None:
        from hpea_analysis.report.render import _jsonable

        _write_atomic(out, json.dumps(_jsonable(doc), indent=2, sort_keys=True, allow_nan=False) + "\n")
        print(f"written: {out}")
    return 0 if not sm["failed"] else 1


# ============================================================================ report section

def verification_section(ctx) -> "Section":  # noqa: F821 - report.Section
    """The report's verification table: one row per VERIFICATION.md check.

    Records come from the sections built before this one (``ctx.cache["sections"]``) and from
    this module's measurers: always for the rows it owns (V6-V10, V19-V21), otherwise only for
    rows no section measured. A row nobody measured is failing with figure "not measured".
    Writes ``verification.json``.
    """
    from hpea_analysis.report.render import Bullets, Section, Table, Text

    built = [s for s in ctx.cache.get("sections", []) if s.key != "verification"]
    pairs = [(s.key, c) for s in built for c in s.checks]
    provided = {_row_of(c.id) for _, c in pairs}
    todo = [s for s in REGISTRY if s.measure and (s.always or s.id not in provided)]
    bar = ctx.progress.stage("verification measurements", total=len({s.measure for s in todo}))
    with bar:
        own, wall = [], {}
        for key in dict.fromkeys(s.measure for s in todo):
            got, w = run_measurers(ctx.params, [s for s in todo if s.measure == key], quick=ctx.quick)
            own += got
            wall.update(w)
            bar.update(1)
    rows = assemble_rows(pairs + [("verification", c) for c in own])
    missing = [not_measured(r.spec, r.spec.unmeasured_reason or "no section or measurer produced this row")
               for r in rows if not r.primary]
    if missing:
        rows = assemble_rows(pairs + [("verification", c) for c in own + missing])
    sec = Section("verification", "Verification table (VERIFICATION.md)")
    n_pass = sum(r.passed for r in rows)
    failing = [r.spec.id for r in rows if not r.passed]
    unmeasured = [r.spec.id for r in rows if not r.measured]
    sec.blocks.append(Text(
        f"One row per check of VERIFICATION.md: **{n_pass} of {len(rows)} pass**. A row that could not be "
        "measured is failing with figure \"not measured\"; none is skipped or loosened. Thresholds marked "
        "(*) are our own engineering choices. The figure is the worst case over everything checked (a "
        "count of problem cases where the check is a set of cases); rows measured by several sections "
        "show each figure and pass only if all pass. `hpea verify` runs the quick rows."))
    table_rows = []
    for r in rows:
        fig = r.figure_text()
        if r.spec.timing and r.measured:
            fig += " (wall clock)"
        table_rows.append([r.spec.id, r.spec.check, fig, r.spec.threshold,
                           "PASS" if r.passed else "FAIL", ", ".join(r.tests) or "none",
                           r.source or "none"])
    sec.blocks.append(Table(["id", "check", "measured figure", "threshold", "result", "backing test",
                             "measured by"], table_rows))
    sup = [[r.spec.id, c.id, c.what, _fmt_fig(c.figure), c.threshold, "PASS" if c.passed else "FAIL"]
           for r in rows for c in r.supplementary]
    if sup:
        sec.blocks.append(Table(["row", "record", "what", "figure", "threshold", "result"], sup,
                                caption="Further records (findings shown with a row, not deciding it)"))
    notes = []
    for r in rows:
        for c in r.primary:
            if c in own and not _is_not_measured(c):
                fn = MEASURERS.get(r.spec.measure)
                if fn is not None and fn.__doc__:
                    notes.append(f"{r.spec.id}: {fn.__doc__.strip().splitlines()[0]}")
    if notes:
        sec.blocks.append(Text("**Measured here** (hpea_analysis.verification):"))
        sec.blocks.append(Bullets(list(dict.fromkeys(notes))))
    if failing:
        sec.blocks.append(Text("**Failing rows:** " + ", ".join(failing)
                               + (f"; not measured: {', '.join(unmeasured)}" if unmeasured else "") + "."))
    recs = records(rows)
    from hpea_analysis.params import params_hash

    sec.json_files["verification.json"] = {
        "records": recs, "params_hash": params_hash(ctx.params), "quick": bool(ctx.quick),
        "summary": {"rows": len(rows), "passed": n_pass, "failing": failing, "not_measured": unmeasured}}
    sec.results = {"rows": len(rows), "passed": n_pass, "failing": failing, "not_measured": unmeasured}
    sec.checks = [c for c in own + missing]
    sec.timings = dict(sorted(wall.items()))
    return sec
