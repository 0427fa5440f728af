"""Appendix A audit (V12): every printed element has a verdict; the discrepancies found are
exactly the ones a hand reading of (A1)-(A9) against (4)-(6) gives."""

import json

import numpy as np
import pytest
import sympy as sp
from numpy.testing import assert_allclose

from hpea_analysis.analysis import appendix_a as AA
from hpea_analysis.model import linear as L
from hpea_analysis.cli import main
from hpea_analysis.control.settings import MPC2Settings, model_for
from hpea_analysis.params import TABLE1 as P

#: Evaluations of the same value through different algebraic forms.
RTOL_ROUNDING = 1e-12


@pytest.fixture(scope="module")
def audit():
    return AA.audit(P)


def test_every_element_has_a_verdict_and_discrepancies_are_listed(audit):
    """72 elements: (A1) 4x4, (A2) 4x5, (A3) 2x4, (A4) 2x2, (A5) 2x2, (A6) 1x2, (A7) 3x3,
    (A8) 3x2, (A9) 1x3. By hand: a11's visible term is +xdot/L_A where (4) gives
    d/dP_A(-P_A xdot/L_A) = -xdot/L_A; b23's denominator reads L_S/2 - L_DV + x_pop where (5)
    gives L_S/2 + L_DV - x_pop. Everything else matches."""
    recs = audit.records
    assert len(recs) == 72 == len(AA.printed_elements())
    assert all(r.verdict for r in recs)
    disc = {(r.matrix, r.name) for r in audit.discrepancies}
    assert disc == {("A1", "a11"), ("A2", "b23")}
    by = {(r.matrix, r.name): r for r in recs}
    # a11: the difference is exactly 2 xdot_pop / L_A, invisible at (16) (v_op = 0)
    a11 = by[("A1", "a11")]
    assert a11.verdict.startswith("truncated in print")
    assert a11.rel_diff_at_op == 0.0
    assert a11.max_rel_diff_spread == pytest.approx(2.0)  # sign flip: |p - d| / max = 2
    # b23 at (16): printed/derived = (L_S/2 + L_DV)/(L_S/2 - L_DV) = 0.18/0.12 = 1.5 -> 1/3
    assert by[("A2", "b23")].rel_diff_at_op == pytest.approx(1.0 / 3.0, rel=RTOL_ROUNDING)
    # a22 is truncated too, but its visible part matches
    assert by[("A1", "a22")].verdict == "truncated in print; visible part matches the derivation"
    for r in recs:
        if (r.matrix, r.name) not in disc:
            assert r.verdict in ("match", "truncated in print; visible part matches the derivation")
            assert r.max_rel_diff_spread <= 1e-12


def test_a11_symbolic_difference_is_twice_the_velocity_term():
    el = next(e for e in AA.printed_elements() if e.name == "a11")
    _, _, diff = AA._printed_derived_symbolic(el)
    LA = AA._p["L_S"] / 2 + AA._p["L_DV"] + AA.x_pop
    assert sp.simplify(diff - 2 * AA.xdot_pop / LA) == 0


def test_mpc2_mpc3_derived_equal_printed_at_table1():
    """(A4)-(A9) at Table 1: C_v_hat/m_L = 0.8 x 44.4 / 10 = 3.552 1/s, 1/m_L = 0.1 1/kg,
    kappa = 70 1/s, T_s = 10 ms."""
    Ts = MPC2Settings().Ts
    m2, m3 = model_for("mpc2", P), model_for("mpc3", P)
    assert_allclose(m2.A, np.eye(2) + Ts * np.array([[0, 1], [0, -3.552]]), rtol=RTOL_ROUNDING)
    assert_allclose(m2.B, Ts * np.array([[0, 0], [0.1, 0.1]]), rtol=RTOL_ROUNDING)
    assert_allclose(m2.C, [[1, 0]])
    assert_allclose(m3.A, np.eye(3) + Ts * np.array([[0, 1, 0], [0, -3.552, 0.1], [0, 0, -70]]),
                    rtol=RTOL_ROUNDING)
    assert_allclose(m3.B, Ts * np.array([[0, 0], [0, 0.1], [70, 0]]), rtol=RTOL_ROUNDING)
    assert_allclose(m3.C, [[1, 0, 0]])
    for name, m in (("mpc2", m2), ("mpc3", m3)):
        pm = AA.printed_model(name, P)
        assert_allclose(pm.A, m.A, rtol=RTOL_ROUNDING)
        assert_allclose(pm.B, m.B, rtol=RTOL_ROUNDING)


def test_printed_model_mpc1_differs_only_in_b23():
    der, prt = model_for("mpc1", P), AA.printed_model("mpc1", P)
    assert prt.B[1, 2] / der.B[1, 2] == pytest.approx(1.5, rel=RTOL_ROUNDING)  # 0.18 / 0.12
    mask = np.ones_like(der.B, dtype=bool)
    mask[1, 2] = False
    assert_allclose(prt.B[mask], der.B[mask], rtol=RTOL_ROUNDING, atol=0)
    assert_allclose(prt.A, der.A, rtol=RTOL_ROUNDING, atol=1e-12)
    assert prt.state_names == der.state_names and prt.input_names == der.input_names


def test_valve_mode_versions_against_fixed_model():
    """9 of 16 realizable; the fixed model's own version is 0 away at (16); valve 1 switched to
    its choked branch at (16) has the gain ratio C_1 / (C_2 r^(1/K) sqrt(1 - r^((K-1)/K)))
    with r = P_A/P_s (by hand from (6), upstream pressure P_s in both branches): 1.009."""
    vm = AA.valve_mode_versions(P, n_grid=3)
    assert sum(v["realizable"] for v in vm) == 9
    own = [v for v in vm if v["is_fixed_model_version"]]
    assert len(own) == 1 and own[0]["rel_diff_B_at_op"] <= RTOL_ROUNDING
    op = L.operating_point(P)
    r = op.P_A / P.P_s
    ratio = P.C_1 / (P.C_2 * r ** (1 / P.K) * np.sqrt(1 - r ** ((P.K - 1) / P.K)))
    v1c = next(v for v in vm if v["modes"] == [L.CHOKED, L.CHOKED, L.UNCHOKED, L.CHOKED])
    assert v1c["gain_ratio_at_op"][0] == pytest.approx(ratio, rel=RTOL_ROUNDING)
    assert v1c["gain_ratio_at_op"][1:] == pytest.approx([1.0, 1.0, 1.0], rel=RTOL_ROUNDING)


def test_orifice_finding_ratios():
    """lambda_8 / A_v(1) = 5e-5 / 4.95e-6 = 10.101 (Table 1 and (7) by hand)."""
    o = AA.orifice_model_finding(P)
    assert o["lambda_8_over_secant"] == pytest.approx(5e-5 / 4.95e-6, rel=1e-12)
    assert o["fit_unit_making_lambda_8_the_secant_m2"] == pytest.approx(5e-5 / 4.95, rel=1e-12)


def test_other_findings_include_15b_stray_column():
    f = AA.other_findings(P)
    assert any(x["where"] == "(15b)" for x in f)


def test_cli_audit_writes_json_and_bad_params_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("m_L = -1.0\n")
    out_bad = tmp_path / "bad_out"
    assert main(["audit", "--params", str(bad), "--out", str(out_bad)]) == 2
    err = capsys.readouterr().err
    assert "m_L" in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out_bad.exists()  # no partial output
    out = tmp_path / "rep"
    assert main(["audit", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "b23" in printed and "a11" in printed
    data = json.loads((out / "appendix_a.json").read_text())
    assert len(data["elements"]) == 72
    assert {(d["matrix"], d["name"]) for d in data["discrepancies"]} == {("A1", "a11"), ("A2", "b23")}
    rec = data["elements"][0]
    for key in ("matrix", "row", "col", "printed", "derived", "printed_at_op", "derived_at_op",
                "rel_diff_at_op", "verdict"):
        assert key in rec
    cl = data["closed_loop_comparison"]
    assert cl["available"] and cl["derived"]["completed"] and cl["printed"]["completed"]


def test_audit_checks_are_data_and_match_the_report_section():
    """V12 computed in analysis; the report's audit section records the same two records."""
    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.sections.audit import audit_section

    checks = AA.audit_checks(P, quick=True)
    assert [c.id for c in checks] == ["V12", "V12"]
    ctx = ReportContext(quick=True)
    from hpea_analysis.sim.golden import golden_scenario

    ctx.cache["appendix_a"] = AA.audit_analysis(P, golden_scenario())
    sec = audit_section(ctx)
    assert [(c.id, c.what, c.figure, c.passed, c.details) for c in sec.checks] == \
        [(c.id, c.what, c.figure, c.passed, c.details) for c in checks]
