"""The registry of the verification matrix (docs/VERIFICATION.md): one :class:`CheckSpec` per row.

:data:`REGISTRY` holds one entry per row (V1..V33): what is checked, how, the pass condition as
printed (``(*)`` marks our own engineering thresholds), the pytest nodes that back it, and the
key of the measurer (:data:`hpea_analysis.verification.measurers.MEASURERS`) that measures it.
:func:`parse_verification_md` reads the matrix's table, so a test can compare the two. The
named tolerances live in :mod:`hpea_analysis.tolerances`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["CheckSpec", "REGISTRY", "REGISTRY_BY_ID", "parse_verification_md"]


@dataclass(frozen=True)
class CheckSpec:
    """One row of VERIFICATION.md.

    Parameters
    ----------
    id : str
        ``"V1"`` .. ``"V33"``.
    check, how, threshold : str
        The "Check", "How" and "Pass" columns as printed.
    own_threshold : bool
        The threshold is our engineering choice ((*) in VERIFICATION.md).
    tests : tuple of str
        Pytest nodes (``file::function``) that assert the property.
    measure : str or None
        Key of :data:`hpea_analysis.verification.measurers.MEASURERS` that measures the row
        (report and ``hpea verify``); None when only another report section measures it, or
        (``derived``) when the row is judged from the other rows' records.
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
    derived : bool
        The row's record is computed from the other rows' records when the rows are assembled
        (V31: the expected findings re-measured), not by a measurer.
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
    derived: bool = False


_T_PROP = "tests/test_properties_mpc.py::"
_T_FAULT = "tests/test_faults.py::"
_T_BAD = "tests/test_bad_data.py::"
_T_VER = "tests/test_verification.py::"
_T_FIND = "tests/test_findings.py::"
_T_REF = "tests/test_references.py::"
_T_ATOM = "tests/test_atomic_outputs.py::"
_T_BACK = "tests/test_backends.py::"
_T_SPARSE = "tests/test_sparse_mpc.py::"
_T_OF = "tests/test_offset_free.py::"
_T_OFP = "tests/test_offset_free_properties.py::"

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
              measure="loops", quick=True, sections=("loops",)),
    CheckSpec("V4", "Margins of each loop",
              "python-control `stability_margins` (and disk margin) for the inner pressure loop, "
              "the linear controller's loops, each MPC's equivalent loop",
              "reported; GM >= 6 dB, PM >= 30 deg (*)", True,
              ("tests/test_analysis.py::test_margins_match_independent_frequency_response",),
              measure="loops", quick=True, sections=("loops",)),
    CheckSpec("V5", "Bandwidth of each loop", "python-control closed-loop -3 dB bandwidth",
              "reported; inner loop faster than the outer loop by >= 3x (*)", True,
              ("tests/test_analysis.py::test_bandwidth_matches_independent_evaluation",),
              measure="loops", quick=True, sections=("loops",)),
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
              measure="audit", quick=True, sections=("audit",)),
    CheckSpec("V13", "Linearization validity",
              "one-step and N_p-step prediction error of each linear model vs the plant over the "
              "operating envelope", "map reported; region where error < 10 % named (*)", True,
              ("tests/test_accuracy.py::test_maps_cover_every_model_and_name_a_region",),
              measure="accuracy", quick=True, sections=("accuracy",)),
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
    CheckSpec("V25", "Backends agree (differential)",
              "every property of V6-V10 for each QP backend (PIQP, DAQP); first inputs of both on "
              "replayed closed-loop samples and hypothesis states",
              "within the certified tolerance; same verdicts", False,
              (_T_PROP + "test_property_backends_agree",
               _T_BACK + "test_replayed_samples_backends_agree",
               _T_BACK + "test_property_backends_same_verdict_and_agree",
               _T_BACK + "test_property_backends_mpc1_accepted_answers_agree",
               _T_PROP + "test_property_qp_certificate_and_bounds",
               _T_PROP + "test_property_soft_constraints_exact",
               _T_PROP + "test_property_closed_loop_inputs_usable_and_in_bounds"),
              measure="backends", quick=True),
    CheckSpec("V26", "Study determinism", "the same study on 1 and on 2 Dask workers; rerun of a finished study",
              "identical stores except timing fields; a rerun computes nothing", False,
              ("tests/test_study_engine.py::test_v26_one_and_two_workers_identical_and_rerun_computes_nothing",),
              unmeasured_reason="starts Dask clusters (minutes): tests/test_study_engine.py measures "
                                "it; a report run does not"),
    CheckSpec("V27", "Study fault tolerance", "a worker killed mid-study; the client interrupted mid-study, then rerun",
              "every planned run stored exactly once, equal to an uninterrupted run", False,
              ("tests/test_study_engine.py::test_v27_worker_killed_mid_study",
               "tests/test_study_engine.py::test_v27_client_interrupted_then_rerun"),
              unmeasured_reason="kills Dask workers and clients: tests/test_study_engine.py measures "
                                "it; a report run does not"),
    CheckSpec("V28", "Atomic outputs",
              "writes that fail half-way (file-size limit, read-only folder, full disk), Ctrl-C",
              "previous files intact; no partial file; one-line message, non-zero exit", False,
              (_T_ATOM + "test_write_failing_half_way_keeps_result_and_timeseries",
               _T_ATOM + "test_failed_write_keeps_the_previous_file",
               _T_ATOM + "test_read_only_folder_is_refused_before_any_work",
               _T_ATOM + "test_wrong_kind_of_output_path",
               _T_ATOM + "test_ctrl_c_exits_130_with_one_line_and_no_partial_file",
               _T_ATOM + "test_group_interrupted_inside_changes_nothing",
               _T_ATOM + "test_group_failed_rename_rolls_back",
               "tests/test_strict_json.py::test_every_report_json_file_is_strict",
               "tests/test_strict_json.py::test_simulate_result_is_strict_json_with_reasons"),
              measure="atomic_outputs", quick=True),
    CheckSpec("V29", "Tabulated references",
              "a scenario exported to CSV at the plant step, at 1 kHz and as sparse breakpoints",
              "same RMSE as the scenario run within 2 %; content above Nyquist refused", False,
              (_T_REF + "test_v29_exports_give_the_scenario_rmse",
               _T_REF + "test_v29_exports_are_within_every_controllers_bandwidth",
               _T_REF + "test_v29_sine_above_the_plant_nyquist_is_refused",
               _T_REF + "test_v29_sine_above_the_controller_nyquist_is_refused",
               _T_REF + "test_v29_csv_rows_that_alias_on_the_plant_grid_are_refused",
               _T_REF + "test_v29_csv_above_the_controller_nyquist_is_refused"),
              measure="references", quick=True),
    CheckSpec("V30", "Report in a browser", "headless chromium opens index.html",
              "every image loads, every equation renders (MathML, non-zero size), no console error, "
              "links resolve", False,
              ("tests/test_browser.py::test_every_image_loads",
               "tests/test_browser.py::test_every_equation_renders_as_mathml",
               "tests/test_browser.py::test_no_console_errors",
               "tests/test_browser.py::test_internal_links_resolve"),
              unmeasured_reason="measured by tests/test_browser.py in `make test` (Debian's chromium, "
                                "installed by `make browser`), not by the report itself"),
    CheckSpec("V31", "Expected findings are strict",
              "each documented finding about the paper (V3, V4, V16-T1, ...) re-measured",
              "reproduces within its band; a finding that vanishes or moves fails `hpea verify`", False,
              (_T_FIND + "test_finding_inside_its_band_is_a_finding",
               _T_FIND + "test_finding_outside_its_band_fails_verify",
               _T_FIND + "test_finding_that_vanishes_fails_verify",
               _T_FIND + "test_shipped_findings_reproduce_the_baseline_figures"),
              quick=True, derived=True),
    CheckSpec("V32", "Offset-free MPC (ours)",
              "ofmpc solves MPC3's QP (same Hessian, bounds, rows, guard and KKT certificate; disturbances "
              "and targets only in the linear term): V2, V6-V9, V25 and the V10 closed loop for it on both "
              "backends over drawn states, disturbance estimates (abs(d) <= 40 N), reference derivatives and "
              "perturbed plants (tests/test_offset_free_properties.py; 20,000 examples per property under "
              "the fuzz profile); the Kalman gain against hand-derived scalar values; a constant unmodelled "
              "8 N force on a friction-free plant; the paper scenario against MPC3",
              "the properties hold as for MPC3; the gain equals the hand values; mean error <= 30 um under "
              "the 8 N force (*) (MPC3 3.5 mm); paper scenario RMSE >= 30 % below MPC3, median <= 1 ms per "
              "sample, 0 solver failures and 0 fallbacks", True,
              (_T_OFP + "test_property_unconstrained_qp_equals_linear_law",
               _T_OFP + "test_unconstrained_law_samples_are_found",
               _T_OFP + "test_property_qp_certificate_and_bounds",
               _T_OFP + "test_property_soft_constraints_exact",
               _T_OFP + "test_property_backends_agree",
               _T_OFP + "test_property_closed_loop_inputs_usable_and_in_bounds",
               _T_OFP + "test_conflicting_settings_rejected_at_build",
               _T_OF + "test_kalman_gain_of_a_scalar_random_walk",
               _T_OF + "test_qp_is_mpc3s_except_for_its_linear_term",
               _T_OF + "test_zero_steady_state_offset_under_a_constant_unmodelled_force",
               _T_OF + "test_rmse_on_the_paper_scenario_is_30_percent_below_mpc3",
               _T_VER + "test_v32_offset_free_record_on_hand_made_figures",
               _T_VER + "test_v32_measured_on_the_paper_scenario"),
              measure="offset_free", quick=True),
    CheckSpec("V33", "Formulations agree (differential)",
              "the condensed and the sparse form of each MPC's QP: the sparse lift "
              "condenses to the guard's Hessian and rows (checked at setup); V6-V9 for the sparse form; "
              "first inputs of both on replayed closed-loop samples, hypothesis states and seeded "
              "envelope samples; the paper scenario's closed loop in both forms",
              "within the certified tolerance; same verdicts; closed-loop RMSE and mean forces equal "
              "within the tolerances stated in tests/test_sparse_mpc.py (*)", True,
              (_T_SPARSE + "test_lift_condenses_to_the_condensed_qp",
               _T_SPARSE + "test_wrong_lift_refused_at_build_time",
               _T_SPARSE + "test_replayed_samples_formulations_agree",
               _T_SPARSE + "test_property_formulations_agree",
               _T_SPARSE + "test_closed_loop_same_figures",
               _T_PROP + "test_property_qp_certificate_and_bounds",
               _T_PROP + "test_property_soft_constraints_exact"),
              measure="formulations", quick=True),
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
