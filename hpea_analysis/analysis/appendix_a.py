"""Appendix A of Rouzbeh & Bone (2020) as printed, audited against the derivation.

The matrices (A1)-(A9) are transcribed here *literally*, as sympy expressions in the
operating-point symbols ``x_pop, xdot_pop, P_Aop, P_Bop`` and the Table 1 symbols of
:mod:`hpea_analysis.model.symbolic`, including what looks wrong. Where the print is truncated
(``a11``, ``a22`` end in "x ..."), the missing factor is a symbol (``trunc_a11``,
``trunc_a22``); the audit completes it with the derived factor and compares the visible part.

The derivation is :mod:`hpea_analysis.model.linear` (Jacobians (12) of the sympy model). The audit
compares every element symbolically and numerically, at (16) and at a spread of other
operating points, and reports a verdict per element (V12). It also quantifies two modelling
findings that the appendix depends on:

* the linear orifice model ``A_v = lambda_8 z + lambda_9`` of MPC1 against the fit (7);
* the 16 versions of f (each valve choked or unchoked, Section 3.1) against the fixed
  operating-point model.

``hpea audit`` (:func:`cli_audit`) prints the element table and writes ``appendix_a.json``;
the report's audit section renders :func:`audit_analysis`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from hpea_analysis.model import linear as L
from hpea_analysis.model import symbolic as S
from hpea_analysis.checks import CheckResult
from hpea_analysis.constants import MPC_NAMES
from hpea_analysis.control.settings import default_settings_for, model_for
from hpea_analysis.params import TABLE1, Params, params_hash

__all__ = ["PrintedElement", "printed_elements", "printed_matrices", "derived_matrices",
           "audit", "AuditRecord", "AuditResult", "printed_model", "orifice_model_finding",
           "valve_mode_versions", "prediction_consequence", "mpc_consequence", "cli_audit",
           "AuditAnalysis", "audit_analysis", "audit_checks", "REL_MATCH", "spread_points"]

# ---------------------------------------------------------------------------- symbols

x_pop = sp.Symbol("x_pop", real=True)
xdot_pop = sp.Symbol("xdot_pop", real=True)
P_Aop = sp.Symbol("P_Aop", positive=True)
P_Bop = sp.Symbol("P_Bop", positive=True)
#: The factors cut off in print after "x ..." in a11 and a22.
TRUNC_A11 = sp.Symbol("trunc_a11", real=True)
TRUNC_A22 = sp.Symbol("trunc_a22", real=True)
OP_SYMBOLS = (P_Aop, P_Bop, x_pop, xdot_pop)

#: Relative difference below which two numeric values are the same (double rounding of
#: expressions evaluated in different algebraic forms, ~1e-16 per operation).
REL_MATCH = 1e-12

_p = S.P


def _printed_mpc1():
    """(A1)-(A3) exactly as printed, continuous brackets: A_d = I + T_s [A], B_d = T_s [B]."""
    K, R, T, Cf = _p["K"], _p["R"], _p["T"], _p["C_f"]
    C1, C2, l8, l9, Ps = _p["C_1"], _p["C_2"], _p["lambda_8"], _p["lambda_9"], _p["P_s"]
    AA, AB, LS, LDV = _p["A_A"], _p["A_B"], _p["L_S"], _p["L_DV"]
    m, Cv = S.m_hat, S.Cv_hat
    LamA = (P_Aop / Ps) ** ((K - 1) / K)
    LamB = (P_Bop / Ps) ** ((K - 1) / K)
    LA = LS / 2 + LDV + x_pop
    LB = LS / 2 + LDV - x_pop
    a = {
        "a11": xdot_pop / LA + R * T / (AA * LA) * TRUNC_A11,
        "a13": (AA * P_Aop * xdot_pop
                + R * T * Cf * l9 * (C1 * P_Aop - C2 * Ps * sp.sqrt(1 - LamA) * (P_Aop / Ps) ** (1 / K))
                / sp.sqrt(T)) / (AA * LA ** 2),
        "a14": -P_Aop / LA,
        "a22": xdot_pop / LB + R * T / (AB * LB) * TRUNC_A22,
        "a23": (AB * P_Bop * xdot_pop
                - R * T * Cf * l9 * (C1 * P_Bop - C2 * Ps * sp.sqrt(1 - LamB) * (P_Bop / Ps) ** (1 / K))
                / sp.sqrt(T)) / (AB * LB ** 2),
        "a24": P_Bop / LB,
        "a41": AA / m,
        "a42": -AB / m,
        "a44": -Cv / m,
    }
    b = {
        "b11": C2 * Cf * R * l8 * Ps * sp.sqrt(T) * sp.sqrt(1 - LamA) * (P_Aop / Ps) ** (1 / K) / (AA * LA),
        "b12": -C1 * Cf * R * l8 * P_Aop * sp.sqrt(T) / (AA * LA),
        # printed denominator: A_B (L_S/2 - L_DV + x_pop)
        "b23": C2 * Cf * R * l8 * Ps * sp.sqrt(T) * sp.sqrt(1 - LamB) * (P_Bop / Ps) ** (1 / K)
        / (AB * (LS / 2 - LDV + x_pop)),
        "b24": -C1 * Cf * R * l8 * P_Bop * sp.sqrt(T) / (AB * LB),
        "b45": 1 / m,
    }
    A = [["a11", 0, "a13", "a14"], ["0", "a22", "a23", "a24"], [0, 0, 0, 1], ["a41", "a42", 0, "a44"]]
    B = [["b11", "b12", 0, 0, 0], [0, 0, "b23", "b24", 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, "b45"]]
    half = sp.Rational(1, 2)
    C = [[0, 0, 1, 0], [half, half, 0, 0]]
    return a, b, A, B, C


#: How each named element reads in print (our transcription of the paper's text).
PRINTED_TEXT = {
    "a11": r"\dot{x}_{pop}/(L_S/2+L_{DV}+x_{pop}) + RT/(A_A(L_S/2+L_{DV}+x_{pop})) \times \dots",
    "a13": r"(A_A P_{Aop}\dot{x}_{pop} + RTC_f\lambda_9(C_1P_{Aop} - C_2P_s\sqrt{1-\Lambda_A}(P_{Aop}/P_s)^{1/K})/\sqrt{T})"
           r"/(A_A(L_S/2+L_{DV}+x_{pop})^2)",
    "a14": r"-P_{Aop}/(L_S/2+L_{DV}+x_{pop})",
    "a22": r"\dot{x}_{pop}/(L_S/2+L_{DV}-x_{pop}) + RT/(A_B(L_S/2+L_{DV}-x_{pop})) \times \dots",
    "a23": r"(A_B P_{Bop}\dot{x}_{pop} - RTC_f\lambda_9(C_1P_{Bop} - C_2P_s\sqrt{1-\Lambda_B}(P_{Bop}/P_s)^{1/K})/\sqrt{T})"
           r"/(A_B(L_S/2+L_{DV}-x_{pop})^2)",
    "a24": r"P_{Bop}/(L_S/2+L_{DV}-x_{pop})",
    "a41": r"A_A/\hat{m}_L", "a42": r"-A_B/\hat{m}_L", "a44": r"-\hat{C}_v/\hat{m}_L",
    "b11": r"C_2C_fR\lambda_8P_s\sqrt{T}\sqrt{1-\Lambda_A}(P_{Aop}/P_s)^{1/K}/(A_A(L_S/2+L_{DV}+x_{pop}))",
    "b12": r"-C_1C_fR\lambda_8P_{Aop}\sqrt{T}/(A_A(L_S/2+L_{DV}+x_{pop}))",
    "b23": r"C_2C_fR\lambda_8P_s\sqrt{T}\sqrt{1-\Lambda_B}(P_{Bop}/P_s)^{1/K}/(A_B(L_S/2-L_{DV}+x_{pop}))",
    "b24": r"-C_1C_fR\lambda_8P_{Bop}\sqrt{T}/(A_B(L_S/2+L_{DV}-x_{pop}))",
    "b45": r"1/\hat{m}_L",
}


@dataclass(frozen=True)
class PrintedElement:
    """One element of (A1)-(A9) as printed.

    ``matrix`` is the printed equation ("A1".."A9"); for (A1), (A2), (A4), (A5), (A7), (A8)
    the element is the entry of the bracket multiplied by T_s (the continuous matrix (12)).
    ``row`` and ``col`` are 1-based, as printed.
    """

    model: str
    matrix: str
    kind: str  # "A", "B", "C"
    row: int
    col: int
    name: str
    printed: sp.Expr
    printed_text: str
    truncated: bool


@lru_cache(maxsize=1)
def printed_elements() -> tuple[PrintedElement, ...]:
    """Every element of (A1)-(A9) as printed, in reading order."""
    a, b, A, B, C = _printed_mpc1()
    out = []

    def add(model, matrix, kind, grid, named):
        for i, row in enumerate(grid):
            for j, e in enumerate(row):
                if isinstance(e, str) and e in named:
                    expr, name, text = named[e], e, PRINTED_TEXT.get(e, e)
                else:
                    expr = sp.sympify(e)
                    name, text = str(expr), str(expr)
                out.append(PrintedElement(model, matrix, kind, i + 1, j + 1, name, expr, text,
                                          name in ("a11", "a22")))

    add("mpc1", "A1", "A", A, a)
    add("mpc1", "A2", "B", B, b)
    add("mpc1", "A3", "C", C, {})
    m, Cv, kap = S.m_hat, S.Cv_hat, _p["kappa"]
    n2 = {"-Cv/m": -Cv / m, "1/m": 1 / m, "kappa": kap, "-kappa": -kap}
    txt = {"-Cv/m": r"-\hat{C}_v/\hat{m}_L", "1/m": r"1/\hat{m}_L", "kappa": r"\kappa", "-kappa": r"-\kappa"}
    PRINTED_TEXT.update(txt)
    add("mpc2", "A4", "A", [[0, 1], [0, "-Cv/m"]], n2)
    add("mpc2", "A5", "B", [[0, 0], ["1/m", "1/m"]], n2)
    add("mpc2", "A6", "C", [[1, 0]], n2)
    add("mpc3", "A7", "A", [[0, 1, 0], [0, "-Cv/m", "1/m"], [0, 0, "-kappa"]], n2)
    add("mpc3", "A8", "B", [[0, 0], [0, "1/m"], ["kappa", 0]], n2)
    add("mpc3", "A9", "C", [[1, 0, 0]], n2)
    return tuple(out)


def printed_matrices(model: str):
    """Printed (A_c, B_c, C) of ``model`` as sympy matrices (truncation symbols kept)."""
    els = [e for e in printed_elements() if e.model == model]
    mats = {}
    for kind in ("A", "B", "C"):
        sub = [e for e in els if e.kind == kind]
        nr, nc = max(e.row for e in sub), max(e.col for e in sub)
        M = sp.zeros(nr, nc)
        for e in sub:
            M[e.row - 1, e.col - 1] = e.printed
        mats[kind] = M
    return mats["A"], mats["B"], mats["C"]


@lru_cache(maxsize=None)
def derived_matrices(model: str):
    """Derived continuous (A_c, B_c, C_c) from the sympy model, in the printed symbols.

    MPC1: Jacobians of the version of f with the valve modes of (16)
    (:data:`hpea_analysis.model.linear.VALVE_MODES_AT_OP`), at the symbolic operating point
    (P_Aop, P_Bop, x_pop, xdot_pop) with u_op = 0, as Section 3.1 chooses.
    """
    if model == "mpc1":
        xs, us, f, g = L.mpc1_version_model(L.VALVE_MODES_AT_OP)
        sub = dict(zip(list(xs), OP_SYMBOLS)) | {s: 0 for s in us}
    elif model == "mpc2":
        xs, us, f, g = S.mpc2_model()
        sub = {}
    elif model == "mpc3":
        xs, us, f, g = S.mpc3_model()
        sub = {}
    else:
        raise ValueError(f"unknown model {model!r}")
    Ac, Bc, Cc, _ = L.symbolic_jacobians(f, g, xs, us)
    return tuple(M.subs(sub) for M in (Ac, Bc, Cc))


@lru_cache(maxsize=1)
def _truncation_completion() -> dict:
    """The factors that would complete a11 and a22: derived minus the visible first term.

    a11 = d(dP_A/dt)/dP_A = -xdot/L_A + RT/(A_A L_A) d(mdot_A)/dP_A, so the factor cut off
    after "x ..." is d(mdot_A)/dP_A (likewise for a22 with chamber B).
    """
    Ac, _, _ = derived_matrices("mpc1")
    LS, LDV, R, T = _p["L_S"], _p["L_DV"], _p["R"], _p["T"]
    LA, LB = LS / 2 + LDV + x_pop, LS / 2 + LDV - x_pop
    f11 = sp.expand(_in_region(Ac[0, 0] + xdot_pop / LA) * _p["A_A"] * LA / (R * T))
    f22 = sp.expand(_in_region(Ac[1, 1] - xdot_pop / LB) * _p["A_B"] * LB / (R * T))
    return {TRUNC_A11: f11, TRUNC_A22: f22}


# ---------------------------------------------------------------------------- numeric evaluation

def _num_args():
    return [list(OP_SYMBOLS), L._param_symbols()]


@lru_cache(maxsize=None)
def _printed_fn(model: str):
    A, B, C = (M.subs(_truncation_completion()) for M in printed_matrices(model))
    return sp.lambdify(_num_args(), [A, B, C], "numpy")


def _values(model: str, p: Params) -> dict:
    """The controller-setting symbol values of ``model`` (Table 1 settings)."""
    return default_settings_for(model).symbol_values(p)


def _op_vector(op) -> np.ndarray:
    return np.asarray(op, dtype=float)


def printed_numeric(model: str, p: Params, op=None):
    """Printed (A_c, B_c, C) at operating point ``op = [P_A, P_B, x_p, v]`` (default (16)).

    Truncated elements are completed with the derived factor (see module notes).
    """
    if op is None:
        op = L.operating_point(p).x_mpc1
    with np.errstate(invalid="ignore"):
        A, B, C = _printed_fn(model)(_op_vector(op), L._param_values(p, _values(model, p)))
    out = tuple(np.array(M, dtype=float) for M in (A, B, C))
    return out


def derived_numeric(model: str, p: Params, op=None):
    """Derived (A_c, B_c, C) by the production code path (:mod:`hpea_analysis.model.linear`).

    For MPC1 this is the Piecewise model (branch chosen by the pressures), u_op = 0.
    """
    if model == "mpc1":
        if op is None:
            op = L.operating_point(p).x_mpc1
        Ac, Bc, Cc, _, _ = L.mpc1_matrices(p, op, np.zeros(5), values=_values("mpc1", p))
        return Ac, Bc, Cc
    m = model_for(model, p)
    return m.Ac, m.Bc, m.Cc


def _rel(a: float, b: float) -> float:
    s = max(abs(a), abs(b))
    return 0.0 if s == 0.0 else abs(a - b) / s


def spread_points(p: Params = TABLE1, inside: bool = True) -> np.ndarray:
    """Operating points [P_A, P_B, x_p, v] other than (16) for the numeric comparison.

    ``inside``: pressures where the valve modes of (16) hold (P > P_cr P_s), which (A1)-(A2)
    assume; otherwise pressures where at least one valve changes branch.
    """
    if inside:
        lo = p.P_cr * p.P_s
        pres = np.linspace(lo + 0.1 * (p.P_s - lo), p.P_s - 0.1 * (p.P_s - lo), 3)
    else:
        pres = np.array([p.P_atm + 0.3 * (p.P_atm / p.P_cr - p.P_atm),
                         0.5 * (p.P_atm / p.P_cr + p.P_cr * p.P_s)])
    xs = np.array([-0.4, 0.0, 0.4]) * p.L_S / 2
    vs = np.array([-0.2, 0.0, 0.2])
    pts = [(a, b, x, v) for a, b, x, v in itertools.product(pres, pres, xs, vs)]
    if not inside:
        op = L.operating_point(p)
        pts = [q for q in pts] + [(op.P_A, q, 0.0, 0.0) for q in pres] + [(q, op.P_B, 0.0, 0.0) for q in pres]
    return np.array(pts, dtype=float)


# ---------------------------------------------------------------------------- the audit

@dataclass(frozen=True)
class AuditRecord:
    """One element of (A1)-(A9): printed vs derived."""

    model: str
    matrix: str
    row: int
    col: int
    name: str
    printed: str
    derived: str
    symbolic_difference: str
    printed_at_op: float
    derived_at_op: float
    rel_diff_at_op: float
    max_rel_diff_spread: float
    max_rel_diff_outside: float | None
    verdict: str
    discrepancy: bool
    note: str
    completion: str = ""

    def to_json(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class AuditResult:
    records: tuple
    n_points_spread: int
    n_points_outside: int
    lambda_9_probe_m2: float

    @property
    def discrepancies(self):
        return [r for r in self.records if r.discrepancy]


def _pretty(e: sp.Expr) -> str:
    return str(e)


@lru_cache(maxsize=1)
def _symbolic_audit() -> tuple:
    """Per element (derived, printed completed, simplified difference): parameter-free, cached."""
    out = []
    for el in printed_elements():
        D, Pc, diff = _printed_derived_symbolic(el)
        out.append((D, Pc, diff))
    return tuple(out)


def _in_region(expr: sp.Expr) -> sp.Expr:
    """Resolve the guards of the unchoked branch inside the valve-mode region of (16).

    :func:`hpea_analysis.model.symbolic.mass_flow_unchoked` writes sqrt(Max(0, 1 - r^((K-1)/K)))
    (a guard against rounding at r = 1); its derivative carries Heaviside(1 - r^...). Where
    (A1)-(A2) apply, P_d < P_u, so 1 - r^((K-1)/K) > 0: Max(0, e) = e and Heaviside(e) = 1.
    """
    def _max(*args):
        rest = [a for a in args if a != 0]
        return rest[0] if len(rest) == 1 and len(args) == 2 else sp.Max(*args)

    return expr.replace(sp.Max, _max).replace(sp.Heaviside, lambda *a: sp.Integer(1))


def _printed_derived_symbolic(el: PrintedElement):
    Ac, Bc, Cc = derived_matrices(el.model)
    D = _in_region({"A": Ac, "B": Bc, "C": Cc}[el.kind][el.row - 1, el.col - 1])
    Pc = el.printed.subs(_truncation_completion()) if el.truncated else el.printed
    diff = sp.powsimp(sp.expand_power_base(sp.expand(Pc - D), force=True), force=True)
    if diff != 0:
        diff = sp.simplify(diff)
    return D, Pc, diff


def audit(p: Params = TABLE1, lambda_9_probe: float = 1e-7) -> AuditResult:
    """Compare every element of (A1)-(A9) with the derivation (V12).

    Symbolic: printed minus derived, simplified. Numeric: relative difference
    ``|printed - derived| / max(|printed|, |derived|)`` at (16) with ``p``, and the largest
    one over :func:`spread_points` (inside the valve-mode region of (16)), each also with
    ``lambda_9 = lambda_9_probe`` so that the lambda_9 terms (zero in Table 1) are exercised;
    for MPC1 also outside that region, where the printed forms no longer apply.
    """
    op16 = L.operating_point(p).x_mpc1
    p9 = p.replace(lambda_9=lambda_9_probe)
    inside = spread_points(p, True)
    outside = spread_points(p, False)
    num = {}
    for model in MPC_NAMES:
        pts = [op16] + (list(inside) if model == "mpc1" else [])
        vals = []
        for q in (p, p9):
            for pt in pts:
                vals.append((printed_numeric(model, q, pt), derived_numeric(model, q, pt)))
        outs = []
        if model == "mpc1":
            for pt in outside:
                outs.append((printed_numeric(model, p9, pt), derived_numeric(model, p9, pt)))
        num[model] = (vals, outs)
    records = []
    for el, (D, Pc, diff) in zip(printed_elements(), _symbolic_audit()):
        k = "ABC".index(el.kind)
        i, j = el.row - 1, el.col - 1
        vals, outs = num[el.model]
        pv0, dv0 = vals[0][0][k][i, j], vals[0][1][k][i, j]
        rel0 = _rel(pv0, dv0)
        rel_spread = max(_rel(a[k][i, j], b[k][i, j]) for a, b in vals)
        rel_out = max((_rel(a[k][i, j], b[k][i, j]) for a, b in outs), default=None)
        sym_zero = diff == 0
        note = ""
        completion = ""
        if el.truncated:
            if sym_zero:
                verdict = "truncated in print; visible part matches the derivation"
            else:
                verdict = "truncated in print; visible part differs from the derivation"
            chamber = "A" if el.name == "a11" else "B"
            completion = _pretty(_truncation_completion()[TRUNC_A11 if chamber == "A" else TRUNC_A22])
            note = (f"cut off after 'x ...'; compared with the cut factor completed by the derivation, "
                    f"d(mdot_{chamber})/dP_{chamber} (proportional to lambda_9 at u_op = 0, so 0 at (16))")
        elif sym_zero:
            verdict = "match"
        else:
            verdict = "discrepancy"
        discrepancy = not sym_zero
        if discrepancy:
            where = ("no effect at (16), where it vanishes" if rel0 <= REL_MATCH
                     else f"relative difference {rel0:.3g} at (16)")
            note = (note + "; " if note else "") + (
                f"printed - derived = {_pretty(diff)}; {where}; largest relative difference over "
                f"the spread {rel_spread:.3g}")
        if not discrepancy and rel_spread > 1e-9:
            verdict = "numeric mismatch"  # symbolic identity but numbers differ: a bug
            discrepancy = True
        if el.model == "mpc1" and rel_out is not None and rel_out > 1e-9 and not discrepancy:
            note = (note + "; " if note else "") + (
                f"outside the valve-mode region of (16) the derived element switches branch "
                f"(max rel. diff {rel_out:.3g})")
        records.append(AuditRecord(
            el.model, el.matrix, el.row, el.col, el.name, el.printed_text, _pretty(D),
            _pretty(diff), float(pv0), float(dv0), float(rel0), float(rel_spread),
            None if rel_out is None else float(rel_out), verdict, bool(discrepancy), note, completion))
    # elements that are implicit in print
    return AuditResult(tuple(records), len(inside) + 1, len(outside), lambda_9_probe)


# ---------------------------------------------------------------------------- printed-matrix models

def printed_model(name: str, p: Params = TABLE1) -> L.LinearModel:
    """The prediction model of ``name`` built from the printed (A1)-(A9) at (16).

    Same coordinates, operating point and affine term as :func:`hpea_analysis.model.linear.model_for`;
    only the matrices are the printed ones (a11/a22 completed with the derived factor, which
    is zero at (16) with u_op = 0 and lambda_9 = 0).
    """
    ref = model_for(name, p)
    Ac, Bc, Cc = printed_numeric(name, p, ref.x_op if name == "mpc1" else None)
    return L._assemble(name + "_printed", Ac, Bc, Cc, ref.Dc, ref.affine / ref.Ts, ref.Ts,
                       ref.state_names, ref.input_names, ref.output_names, ref.x_op, ref.u_op,
                       {"source": "Appendix A as printed"})


# ---------------------------------------------------------------------------- findings

def orifice_model_finding(p: Params = TABLE1) -> dict:
    """The linear orifice model A_v = lambda_8 z + lambda_9 of MPC1 against the fit (7).

    Ratios of lambda_8 to the secant, least-squares slope and tangents of (7) with the
    plant's fit unit, and the fit unit for which lambda_8 would be the secant.
    """
    g = L.orifice_gains(p)
    sec = g["secant_m2"]
    fit_units_at_1 = sec / p.orifice_fit_unit
    return {
        "lambda_8_m2": p.lambda_8,
        "orifice_fit_unit_m2": p.orifice_fit_unit,
        "A_v_at_1_m2": g["A_v_at_1_m2"],
        "A_v_at_0plus_m2": g["A_v_at_0plus_m2"],
        "secant_m2": sec,
        "lsq_slope_m2": g["lsq_m2"],
        "tangent_max_m2": g["tangent_max_m2"],
        "z_tangent_max": g["z_tangent_max"],
        "tangent_at_m2": g["tangent_at"],
        "lambda_8_over_secant": p.lambda_8 / sec,
        "lambda_8_over_lsq": p.lambda_8 / g["lsq_m2"],
        "lambda_8_over_tangent_max": p.lambda_8 / g["tangent_max_m2"],
        "fit_unit_making_lambda_8_the_secant_m2": p.lambda_8 / fit_units_at_1,
        "dead_band_z_below_1pct_of_A_v1": float(
            g["z_grid"][np.argmax(g["A_v_grid_m2"] >= 0.01 * g["A_v_at_1_m2"])]),
    }


def valve_mode_versions(p: Params = TABLE1, n_grid: int = 7) -> list[dict]:
    """The 16 versions of MPC1's f (Section 3.1) against the fixed operating-point model.

    For each combination of valve branches: whether some pair of chamber pressures realizes
    it (:func:`hpea_analysis.model.linear.mode_region`), and the valve gains (B_c columns 1-4) of
    that version relative to the fixed model of (16):

    * ``at_op``: the version's formulas evaluated at (16) itself (the branch effect alone);
    * ``in_region``: the version at points of its own region (x_p = v = 0, u = 0; an
      ``n_grid`` x ``n_grid`` pressure grid), what a model re-linearized at the current
      state would use: the min and max gain ratio per valve and the largest
      ``||B_c - B_c,fixed||_F / ||B_c,fixed||_F``.
    """
    op = L.operating_point(p)
    _, B0, _, _, _ = L.mpc1_matrices(p, op.x_mpc1, op.u_mpc1, values=_values("mpc1", p))
    gains0 = np.array([B0[0, 0], B0[0, 1], B0[1, 2], B0[1, 3]])
    nB0 = np.linalg.norm(B0[:2, :4])
    out = []
    for modes in itertools.product((L.CHOKED, L.UNCHOKED), repeat=4):
        _, Bv, _, _, _ = L.mpc1_matrices(p, op.x_mpc1, op.u_mpc1, modes=modes, values=_values("mpc1", p))
        g_op = np.array([Bv[0, 0], Bv[0, 1], Bv[1, 2], Bv[1, 3]])
        rec = {"modes": list(modes), "is_fixed_model_version": tuple(modes) == L.VALVE_MODES_AT_OP,
               "gain_ratio_at_op": (g_op / gains0).tolist(),
               "rel_diff_B_at_op": float(np.linalg.norm(Bv[:2, :4] - B0[:2, :4]) / nB0)}
        reg = L.mode_region(modes, p)
        rec["realizable"] = all(r is not None for r in reg)
        rec["region_P_A_Pa"] = None if reg[0] is None else list(reg[0])
        rec["region_P_B_Pa"] = None if reg[1] is None else list(reg[1])
        if rec["realizable"]:
            ratios, rels = [], []
            for PA in np.linspace(*reg[0], n_grid + 2)[1:-1]:
                for PB in np.linspace(*reg[1], n_grid + 2)[1:-1]:
                    _, Bg, _, _, _ = L.mpc1_matrices(p, [PA, PB, 0.0, 0.0], np.zeros(5), modes=modes,
                                                       values=_values("mpc1", p))
                    g = np.array([Bg[0, 0], Bg[0, 1], Bg[1, 2], Bg[1, 3]])
                    ratios.append(g / gains0)
                    rels.append(np.linalg.norm(Bg[:2, :4] - B0[:2, :4]) / nB0)
            ratios = np.array(ratios)
            rec["gain_ratio_min_in_region"] = ratios.min(axis=0).tolist()
            rec["gain_ratio_max_in_region"] = ratios.max(axis=0).tolist()
            rec["max_rel_diff_B_in_region"] = float(max(rels))
        else:
            rec["gain_ratio_min_in_region"] = rec["gain_ratio_max_in_region"] = None
            rec["max_rel_diff_B_in_region"] = None
        out.append(rec)
    return out


def prediction_consequence(p: Params = TABLE1) -> dict:
    """What the printed MPC1 matrices change in the model's own one-step prediction.

    Valve 3 at u_v3 = 0.1 for one sample from (16): predicted P_B rise and F_p change with the
    printed (A1)-(A2) and with the derived matrices; and the printed/derived valve-3 gain.
    """
    der, prt = model_for("mpc1", p), printed_model("mpc1", p)
    u = np.array([0.0, 0.0, 0.1, 0.0, 0.0])
    out = {"u_v3": 0.1}
    for tag, m in (("derived", der), ("printed", prt)):
        x = m.A @ np.zeros(4) + m.B @ u + m.affine
        out[f"dP_B_{tag}_Pa"] = float(x[1])
        out[f"dF_p_{tag}_N"] = float(p.A_A * x[0] - p.A_B * x[1])
    out["b23_printed_over_derived"] = float(prt.B[1, 2] / der.B[1, 2])
    return out


def mpc_consequence(p: Params = TABLE1) -> dict:
    """Unconstrained MPC1 law from the printed matrices vs from the derived ones.

    Uses :func:`hpea_analysis.control.mpc.build_mpc` (``model=`` the printed model) if it
    is available; returns ``{"available": False, "reason": ...}`` otherwise. Reports the
    closed-loop spectral radius of each law on the derived model and the gains' difference.
    """
    try:
        from hpea_analysis.control.mpc import build_mpc
    except ImportError as exc:
        return {"available": False, "reason": f"controllers.mpc not importable: {exc}"}
    from hpea_analysis.analysis.loops import mpc_closed_loop_on_model

    der = model_for("mpc1", p)
    prt = printed_model("mpc1", p)
    res = {"available": True}
    for tag, model in (("derived", None), ("printed", prt)):
        mpc = build_mpc("mpc1", p, model=model)
        law = mpc.unconstrained_law()
        cl = mpc_closed_loop_on_model(law, der)
        res[f"spectral_radius_on_derived_model_{tag}_law"] = float(np.max(np.abs(cl.poles())))
        res[f"K_x_{tag}"] = np.asarray(law.K_x).tolist()
    Kd, Kp = np.asarray(res["K_x_derived"]), np.asarray(res["K_x_printed"])
    res["rel_diff_K_x"] = float(np.linalg.norm(Kp - Kd) / np.linalg.norm(Kd))
    return res


#: Summary fields of a closed-loop run compared between the derived and the printed MPC1.
_CL_FIELDS = ("rmse_mm", "max_abs_error_mm", "mean_abs_fp_N", "mean_abs_fe_N", "solver_failures",
              "fallbacks", "bound_violations", "completed", "abort_reason", "n_ctrl_samples")


def closed_loop_comparison(p: Params, source) -> dict:
    """MPC1 on the nonlinear plant with the derived and with the printed (A1)-(A3) (V12 consequence).

    Uses :func:`hpea_analysis.sim.loop.simulate` with ``SimOptions(mpc_model=...)``; returns
    ``{"available": False, ...}`` if the closed loop cannot be imported.
    """
    try:
        from hpea_analysis.analysis.metrics import summary
        from hpea_analysis.sim.loop import run
    except ImportError as exc:
        return {"available": False, "reason": f"closed loop not importable: {exc}"}
    out = {"available": True, "scenario": getattr(source, "name", type(source).__name__)}
    for tag, model in (("derived", None), ("printed", printed_model("mpc1", p))):
        s = summary(run("mpc1", source, p, model=model))
        out[tag] = {k: s[k] for k in _CL_FIELDS}
    return out


def other_findings(p: Params = TABLE1) -> list[dict]:
    """Printed details outside (A1)-(A9) that the models depend on."""
    o = orifice_model_finding(p)
    return [
        {"where": "(15b)", "printed": r"[u_{v1}-u_{v1op}, ..., u_{v4}-u_{v4op}, F_e(k) & -F_{eop}]",
         "derived": "[u_v1 - u_v1op, ..., u_v4 - u_v4op, F_e - F_eop] (5 entries)",
         "verdict": "typesetting error: a stray column separator splits F_e(k) - F_eop into two "
                    "entries (6 instead of 5); (A2) has 5 columns, consistent with the derivation",
         "consequence": "none (F_eop = 0)"},
        {"where": "Section 3.3 text", "printed": "input vector and output defined by (18a) and (18b)",
         "derived": "(18b) and (18c)", "verdict": "reference typo", "consequence": "none"},
        {"where": "Table 1 lambda_8 with (7)",
         "printed": f"lambda_8 = {p.lambda_8:g} m^2, lambda_9 = {p.lambda_9:g}",
         "derived": (f"secant of (7) = {o['secant_m2']:.4g} m^2, least-squares slope {o['lsq_slope_m2']:.4g}"
                     f" m^2, steepest tangent {o['tangent_max_m2']:.4g} m^2 at z = {o['z_tangent_max']:.3f}"
                     f" (fit unit {p.orifice_fit_unit:g} m^2)"),
         "verdict": (f"lambda_8 is {o['lambda_8_over_secant']:.3g}x the secant and {o['lambda_8_over_tangent_max']:.3g}x"
                     " the steepest tangent of the plant's orifice; it equals the secant if (7) is read in units"
                     f" of {o['fit_unit_making_lambda_8_the_secant_m2']:.4g} m^2"),
         "consequence": "MPC1's valve columns of B_d (b11, b12, b23, b24) are ~10x the plant's effective gain"},
    ]


# ---------------------------------------------------------------------------- CLI and report

def audit_json(p: Params = TABLE1, source=None) -> dict:
    """Everything ``hpea audit`` writes to ``appendix_a.json``.

    With a reference ``source`` (a scenario), also MPC1's closed loop on the printed matrices
    (:func:`closed_loop_comparison`); the unconstrained-law comparison is always included.
    """
    res = audit(p)
    extra = {"mpc_consequence": mpc_consequence(p)}
    if source is not None:
        extra["closed_loop_comparison"] = closed_loop_comparison(p, source)
    return extra | {
        "params_sha256": params_hash(p),
        "operating_point_16": dict(zip(("P_A_Pa", "P_B_Pa", "x_p_m", "v_m_s"),
                                       L.operating_point(p).x_mpc1.tolist())),
        "valve_modes_at_op": list(L.valve_modes(*L.operating_point(p).x_mpc1[:2], p)),
        "relative_difference": "|printed - derived| / max(|printed|, |derived|), 0 when both are 0",
        "n_points_spread": res.n_points_spread,
        "n_points_outside_mode_region": res.n_points_outside,
        "lambda_9_probe_m2": res.lambda_9_probe_m2,
        "elements": [r.to_json() for r in res.records],
        "discrepancies": [r.to_json() for r in res.discrepancies],
        "orifice_linear_model": orifice_model_finding(p) | {"z_grid": None, "A_v_grid_m2": None},
        "valve_mode_versions": valve_mode_versions(p),
        "prediction_consequence": prediction_consequence(p),
        "other_findings": other_findings(p),
    }


def format_table(records) -> str:
    """Plain-text table of audit records (one line each)."""
    head = f"{'mat':<4}{'el':<8}{'printed@16':>14}{'derived@16':>14}{'rel@16':>10}{'max rel':>10}  verdict"
    lines = [head, "-" * len(head)]
    for r in records:
        lines.append(f"{r.matrix:<4}{r.name + f'[{r.row},{r.col}]':<8}{r.printed_at_op:>14.6g}"
                     f"{r.derived_at_op:>14.6g}{r.rel_diff_at_op:>10.3g}{r.max_rel_diff_spread:>10.3g}  {r.verdict}")
    return "\n".join(lines)


def cli_audit(args) -> int:
    """``hpea audit [--params FILE] [--out DIR]``: print the element table and discrepancies,
    write ``DIR/appendix_a.json``. Bad parameters raise before anything is written."""
    from pathlib import Path

    from hpea_analysis.control.config import load_config
    from hpea_analysis.files import check_output_dir, write_json
    from hpea_analysis.sim.scenarios import paper_scenario

    p = load_config(getattr(args, "params", None)).params
    out = getattr(args, "out", None)
    if out is not None:
        out = check_output_dir(Path(out), "--out")
    data = audit_json(p, paper_scenario())
    res_records = [AuditRecord(**r) for r in data["elements"]]
    print("Appendix A audit: (A1)-(A9) as printed vs the derivation (continuous brackets of (13)).")
    print(f"Numeric: at (16) and {data['n_points_spread'] - 1} other points "
          f"(x2 with lambda_9 = {data['lambda_9_probe_m2']:g} m^2).\n")
    print(format_table(res_records))
    print("\nDiscrepancies:")
    for r in data["discrepancies"]:
        print(f"  ({r['matrix']}) {r['name']}: {r['verdict']}. {r['note']}")
    o = data["orifice_linear_model"]
    print(f"\nLinear orifice model: lambda_8 = {o['lambda_8_m2']:g} m^2 is {o['lambda_8_over_secant']:.3f}x "
          f"the secant of (7) ({o['secant_m2']:.4g} m^2) and {o['lambda_8_over_tangent_max']:.3f}x its "
          f"steepest tangent.")
    n_real = sum(v["realizable"] for v in data["valve_mode_versions"])
    print(f"Valve-mode versions of f: {n_real} of 16 realizable at some pressures.")
    mc = data["mpc_consequence"]
    if mc.get("available"):
        print(f"Unconstrained MPC1 law, printed vs derived matrices: rel. diff of K_x {mc['rel_diff_K_x']:.3g}; "
              f"spectral radius on the derived model {mc['spectral_radius_on_derived_model_printed_law']:.4f} "
              f"vs {mc['spectral_radius_on_derived_model_derived_law']:.4f}.")
    cl = data["closed_loop_comparison"]
    if cl.get("available"):
        print(f"MPC1 closed loop ({cl['scenario']}): RMSE {cl['derived']['rmse_mm']:.2f} mm (derived) vs "
              f"{cl['printed']['rmse_mm']:.2f} mm (printed matrices).")
    else:
        print(f"MPC1 closed loop on the printed matrices: pending ({cl['reason']}).")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "appendix_a.json", data)
        print(f"\nwrote {out / 'appendix_a.json'}")
    return 0


# ---------------------------------------------------------------------------- verdict (V12)

@dataclass(frozen=True)
class AuditAnalysis:
    """The Appendix A audit as data and its verdicts.

    Attributes
    ----------
    data : dict
        :func:`audit_json` (what ``appendix_a.json`` holds).
    checks : list[CheckResult]
        The two V12 records: (A1)-(A9) against the derivation (each element matches or is listed
        as a discrepancy), and (A4)-(A9) equal to the derivation within :data:`REL_MATCH`.
    """

    data: dict
    checks: list

    @property
    def discrepancies(self) -> list[dict]:
        """The elements whose verdict is not a match."""
        return self.data["discrepancies"]


def _audit_verdicts(data: dict) -> list[CheckResult]:
    """V12 from :func:`audit_json`'s elements and discrepancies."""
    els = data["elements"]
    disc = data["discrepancies"]
    n_disc = len(disc)
    worst = max((r["rel_diff_at_op"] for r in disc), default=0.0)
    check1 = CheckResult(
        "V12", "Appendix A as printed vs derivation", float(n_disc),
        "each element matches, or is listed as a discrepancy with its size", True,
        "tests/test_appendix_a.py::test_every_element_has_a_verdict_and_discrepancies_are_listed",
        details={"n_elements": len(els), "n_discrepancies": n_disc,
                 "discrepancies": [f"{r['matrix']} {r['name']}: {r['verdict']}" for r in disc],
                 "worst_rel_diff_at_op": worst})
    check2 = CheckResult(
        "V12", "MPC2/MPC3 matrices (A4)-(A9) equal the derivation at Table 1", float(max(
            r["max_rel_diff_spread"] for r in els if r["model"] != "mpc1")),
        f"rel. diff <= {REL_MATCH:g}", all(r["max_rel_diff_spread"] <= REL_MATCH for r in els if r["model"] != "mpc1"),
        "tests/test_appendix_a.py::test_mpc2_mpc3_derived_equal_printed_at_table1")
    return [check1, check2]


def audit_analysis(p: Params = TABLE1, source=None) -> AuditAnalysis:
    """:func:`audit_json` and its V12 verdicts.

    Parameters
    ----------
    p : Params
        Parameter set.
    source : Scenario or Reference, optional
        With a reference, also MPC1's closed loop on the printed matrices (not part of V12).
    """
    data = audit_json(p, source)
    return AuditAnalysis(data=data, checks=_audit_verdicts(data))


def audit_checks(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V12 as the report's audit section records it. The closed-loop comparison does not enter
    V12, so none is run (``quick`` is accepted for the common signature and changes nothing)."""
    return audit_analysis(p, None).checks
