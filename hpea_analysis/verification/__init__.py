"""The verification matrix (docs/VERIFICATION.md) as code.

Modules, from the bottom up:

* :mod:`~hpea_analysis.verification.registry`: :class:`CheckSpec`, one per row V1..V25, V31
  (:data:`REGISTRY`), and :func:`parse_verification_md`;
* :mod:`~hpea_analysis.verification.findings`: the expected findings about the paper
  (``hpea_analysis/data/findings.toml``, :func:`load_findings`, :class:`Finding`);
* :mod:`~hpea_analysis.verification.verdicts`: rows, their verdicts (pass, finding, fail:
  :func:`judge`, row V31) and ``verification.json`` records, data only (:func:`assemble_rows`,
  :func:`records`, :func:`not_measured`);
* :mod:`~hpea_analysis.verification.mutations`: invalid input files (V20, V21) and
  :func:`cli_rejects`;
* :mod:`~hpea_analysis.verification.doubles`: solver-session and controller doubles (a public
  testing module);
* :mod:`~hpea_analysis.verification.draws` and :mod:`~hpea_analysis.verification.runs`: seeded
  samples, cases and closed-loop runs;
* :mod:`~hpea_analysis.verification.backends`: V25, the QP backends compared on the same QPs
  (:func:`certified_error`, :func:`compare_backends`, :func:`measure_backends`);
* :mod:`~hpea_analysis.verification.measurers`: the ``measure_*`` functions, :data:`MEASURERS`,
  :func:`run_measurers`, :func:`quick_checks`;
* :mod:`~hpea_analysis.verification.command`: ``hpea verify`` (:func:`cli_verify`).

Nothing here imports the report; the report's verification table (its ``sections/verification``
module) renders what these modules compute. The
named tolerances are in :mod:`hpea_analysis.tolerances`.
"""

from __future__ import annotations

from hpea_analysis.checks import Verdict
from hpea_analysis.tolerances import (BOUND_TOL, HESSIAN_COND_MAX, JAC_RTOL, KKT_TOL, LAW_TOL, RATE_TOL,
                                      SLACK_TOL)
from hpea_analysis.verification.command import cli_verify, print_table, verify_document
from hpea_analysis.verification.doubles import (FAULT_KINDS, FaultSession, Recorder, SpySession, fault_factory,
                                                spy_factory)
from hpea_analysis.verification.draws import (MPC_NAMES, OBS_ARRAYS, OBS_FIELDS, RunCase, bad_observation,
                                              draw_jacobian_point, draw_sample, hard_qp_feasible,
                                              model_data, perturbed_params, plan_excess)
from hpea_analysis.verification.measurers import (MEASURERS, V9_COUNTEREXAMPLES, ReportTable,
                                                  conflicting_settings, jacobian_errors, measure_accuracy,
                                                  measure_audit, measure_faults, measure_golden,
                                                  measure_hessians, measure_invalid_inputs, measure_jacobians,
                                                  measure_loops, measure_nonfinite, measure_plant,
                                                  measure_qp_properties, measure_real_time,
                                                  measure_unconstrained_law, quick_checks, report_measurements,
                                                  report_table, run_measurers)
from hpea_analysis.verification.findings import (FINDINGS_ROW, Finding, FindingsError, default_findings,
                                                 findings_from_mapping, load_findings)
from hpea_analysis.verification.mutations import (BASE_CSV, Mutation, cli_rejects, load_mutation,
                                                  parameter_mutations, params_to_toml, reference_csv_mutations,
                                                  run_cli, scenario_mutations, write_mutation)
from hpea_analysis.verification.registry import REGISTRY, REGISTRY_BY_ID, CheckSpec, parse_verification_md
from hpea_analysis.verification.runs import check_fault_run, closed_loop_figures, fault_run, random_run, run_case
from hpea_analysis.verification.verdicts import (NOT_MEASURED, Judgement, Row, assemble_rows, findings_record,
                                                 format_figure, is_not_measured, judge, not_measured, records,
                                                 row_of)

__all__ = [
    # registry and tolerances
    "CheckSpec", "REGISTRY", "REGISTRY_BY_ID", "parse_verification_md",
    "HESSIAN_COND_MAX", "LAW_TOL", "KKT_TOL", "BOUND_TOL", "RATE_TOL", "SLACK_TOL", "JAC_RTOL",
    # findings and verdicts
    "Verdict", "Finding", "FindingsError", "FINDINGS_ROW", "load_findings", "default_findings",
    "findings_from_mapping", "Judgement", "judge", "findings_record",
    "NOT_MEASURED", "Row", "assemble_rows", "records", "not_measured", "is_not_measured", "format_figure",
    "row_of",
    # mutations
    "Mutation", "params_to_toml", "parameter_mutations", "scenario_mutations", "BASE_CSV",
    "reference_csv_mutations", "write_mutation", "load_mutation", "run_cli", "cli_rejects",
    # doubles
    "SpySession", "FaultSession", "FAULT_KINDS", "spy_factory", "fault_factory", "Recorder",
    # draws and runs
    "MPC_NAMES", "draw_sample", "model_data", "plan_excess", "hard_qp_feasible",
    "perturbed_params", "RunCase", "OBS_ARRAYS", "OBS_FIELDS", "bad_observation", "draw_jacobian_point",
    "run_case", "random_run", "closed_loop_figures", "fault_run", "check_fault_run",
    # measurers
    "measure_hessians", "measure_unconstrained_law", "measure_qp_properties", "V9_COUNTEREXAMPLES",
    "conflicting_settings", "measure_faults", "measure_nonfinite", "measure_invalid_inputs",
    "jacobian_errors", "measure_jacobians", "measure_golden", "measure_plant", "measure_real_time",
    "measure_loops", "measure_audit", "measure_accuracy", "MEASURERS", "run_measurers", "quick_checks",
    "ReportTable", "report_measurements", "report_table",
    # hpea verify
    "verify_document", "print_table", "cli_verify",
]
