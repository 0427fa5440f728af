"""The equations of Rouzbeh & Bone (2020), typed once, in sympy.

This module is the single source of the model. The numeric plant (:mod:`hpea_analysis.model.plant`,
through :mod:`hpea_analysis.model.codegen`), the Jacobians and the linear models of MPC1/2/3
(:mod:`hpea_analysis.model.linear`) and the inner-loop laws (:mod:`hpea_analysis.controllers`)
are all generated from the expressions built here. No numerics live here.

States of the full plant (in this order)::

    x = [x_p, v, P_A, P_B, z_1, z_2, z_3, z_4]

with ``v = dx_p/dt`` and ``z_i`` the normalized spool displacement of valve i (eq. (8)).
Inputs::

    u = [u_v1, u_v2, u_v3, u_v4, F_e]

Valve 1 charges chamber A from the supply, valve 2 vents A to atmosphere, valves 3 and 4
do the same for chamber B (Figure 1, eq. (9)).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import re

import sympy as sp
from sympy.printing.mathml import MathMLPresentationPrinter

from hpea_analysis.params import Params

# ---------------------------------------------------------------------------- symbols

#: One positive/real sympy symbol per scalar numeric field of :class:`Params`.
PARAM_NAMES: tuple[str, ...] = tuple(
    f.name for f in fields(Params) if f.type in ("float", float)
)
#: Symbols of controller settings (hpea_analysis.control.settings): PD gains (26)-(27) and
#: the force lag (24); their values come as ``param_subs(p, values)``.
SETTING_NAMES: tuple[str, ...] = ("K_Pc", "K_Dc", "K_Pm", "K_Dm", "kappa")
_POSITIVE = {"m_L", "A_A", "A_B", "L_S", "L_DV", "P_atm", "P_s", "R", "T", "K", "C_1", "C_2",
             "C_f", "P_cr", "tau_v", "orifice_fit_unit", "kappa"}
P = {n: sp.Symbol(n, positive=True) if n in _POSITIVE else sp.Symbol(n, real=True)
     for n in PARAM_NAMES + SETTING_NAMES}
#: Model (hatted) mass and viscous friction used by the MPC models, Section 4.
m_hat = sp.Symbol("m_L_hat", positive=True)
Cv_hat = sp.Symbol("C_v_hat", positive=True)

x_p, v = sp.symbols("x_p v", real=True)
P_A, P_B = sp.symbols("P_A P_B", positive=True)
z = sp.symbols("z_1:5", real=True)
u_v = sp.symbols("u_v1:5", real=True)
F_e = sp.Symbol("F_e", real=True)
F_f = sp.Symbol("F_f", real=True)  # friction force, supplied by the stick-slip logic
F_pd = sp.Symbol("F_pd", real=True)  # desired pneumatic force (MPC2/3 input)
F_p_sym = sp.Symbol("F_p", real=True)  # pneumatic force as a state (MPC3)

STATE_NAMES = ("x_p", "v", "P_A", "P_B", "z_1", "z_2", "z_3", "z_4")
INPUT_NAMES = ("u_v1", "u_v2", "u_v3", "u_v4", "F_e")
STATES = sp.Matrix([x_p, v, P_A, P_B, *z])
INPUTS = sp.Matrix([*u_v, F_e])


# ---------------------------------------------------------------------------- (1)-(9)

def pneumatic_force(pA=P_A, pB=P_B):
    """Pneumatic piston force, eq. (3)."""
    return (pA - P["P_atm"]) * P["A_A"] - (pB - P["P_atm"]) * P["A_B"]


def friction(vel=v, F_applied=None):
    """Stick-slip friction, eq. (2), as a sympy Piecewise of velocity and applied force.

    The case ``|F| = F_sf`` exactly (left open by the paper) is taken as sticking.
    """
    if F_applied is None:
        F_applied = pneumatic_force() + F_e
    Fs, Fk, Cv = P["F_sf"], P["F_kf"], P["C_v"]
    return sp.Piecewise(
        (-F_applied, sp.And(sp.Eq(vel, 0), sp.Abs(F_applied) <= Fs)),
        (-Fs * sp.sign(F_applied), sp.Eq(vel, 0)),
        (-Fk * sp.sign(vel) - Cv * vel, True),
    )


def chamber_volume_length(chamber: str, xp=x_p):
    """Equivalent length L_S/2 + L_DV +/- x_p of a chamber, denominators of (4)-(5)."""
    base = P["L_S"] / 2 + P["L_DV"]
    return base + xp if chamber == "A" else base - xp


def pressure_rate_A(mdot_A, pA=P_A, xp=x_p, vel=v):
    """Chamber A pressure dynamics, eq. (4)."""
    L = chamber_volume_length("A", xp)
    return P["R"] * P["T"] / (P["A_A"] * L) * mdot_A - pA / L * vel


def pressure_rate_B(mdot_B, pB=P_B, xp=x_p, vel=v):
    """Chamber B pressure dynamics, eq. (5)."""
    L = chamber_volume_length("B", xp)
    return P["R"] * P["T"] / (P["A_B"] * L) * mdot_B + pB / L * vel


def mass_flow_choked(A_v, P_u):
    """Choked branch of eq. (6)."""
    return P["C_1"] * A_v * P["C_f"] * P_u / sp.sqrt(P["T"])


def mass_flow_unchoked(A_v, P_u, P_d):
    """Unchoked branch of eq. (6)."""
    r = P_d / P_u
    K = P["K"]
    # Max(0, .) is the identity on the domain P_d <= P_u; it keeps float rounding of the ratio
    # at P_d = P_u (r = 1 + 1 ulp) from producing sqrt(-eps) = NaN in generated code.
    return (P["C_2"] * A_v * P["C_f"] * P_u / sp.sqrt(P["T"]) * r ** (1 / K)
            * sp.sqrt(sp.Max(0, 1 - r ** ((K - 1) / K))))


def mass_flow(A_v, P_u, P_d):
    """Orifice mass flow from ``P_u`` to ``P_d``, eq. (6), choked and unchoked.

    Defined for ``P_d <= P_u``; see :func:`orifice_flow` for either direction.
    """
    return sp.Piecewise(
        (mass_flow_choked(A_v, P_u), P_d / P_u <= P["P_cr"]),
        (mass_flow_unchoked(A_v, P_u, P_d), True),
    )


def orifice_flow(A_v, P_1, P_2):
    """Signed mass flow from port 1 to port 2 through an open orifice, eq. (6).

    The paper's (6) assumes ``P_u`` is the higher pressure. A chamber can overshoot the
    supply or fall below atmosphere (expansion with closed valves); the flow then reverses,
    with the roles of the ports swapped. This keeps the plant physical at the edges.
    """
    return sp.Piecewise(
        (0, sp.Eq(P_1, P_2)),  # exact zero, whatever the rounding of P_2/P_1
        (mass_flow(A_v, P_1, P_2), P_1 > P_2),
        (-mass_flow(A_v, P_2, P_1), True),
    )


def orifice_area(zz):
    """Valve orifice area from normalized spool displacement, eq. (7), in m^2.

    The fit's own unit is converted by the parameter ``orifice_fit_unit`` (a modelling
    choice, see the report's Modelling choices section).
    """
    a = sp.Abs(zz)
    poly = (P["lambda_1"] + P["lambda_2"] * a + P["lambda_3"] * a**2 + P["lambda_4"] * a**3
            + P["lambda_5"] * a**4)
    return P["orifice_fit_unit"] * sp.sign(zz) * poly * (1 - sp.tanh(P["lambda_6"] * a + P["lambda_7"]))


def orifice_area_linear(zz):
    """Linear orifice model A_v = lambda_8 z + lambda_9 of MPC1 (Section 3.1, assumption 3)."""
    return P["lambda_8"] * zz + P["lambda_9"]


def spool_rate(zz, uu):
    """Spool lag, eq. (8): dz/dt = (u_v - z)/tau_v."""
    return (uu - zz) / P["tau_v"]


def valve_flows(area, pA=P_A, pB=P_B, openings=z):
    """Mass flows of the four valves [V1: supply->A, V2: A->atm, V3: supply->B, V4: B->atm]."""
    Ps, Pa = P["P_s"], P["P_atm"]
    return (orifice_flow(area(openings[0]), Ps, pA),
            orifice_flow(area(openings[1]), pA, Pa),
            orifice_flow(area(openings[2]), Ps, pB),
            orifice_flow(area(openings[3]), pB, Pa))


def chamber_flows(area, pA=P_A, pB=P_B, openings=z):
    """Net mass flows into the chambers, eq. (9)."""
    m1, m2, m3, m4 = valve_flows(area, pA, pB, openings)
    return m1 - m2, m3 - m4


def plant_rhs(F_friction=F_f) -> sp.Matrix:
    """Full nonlinear plant dx/dt = f(x, u, F_f), eqs. (1), (3)-(9).

    The friction force enters as a symbol (the fixed-step integrator evaluates (2) with its
    stick-slip logic); :func:`plant_rhs_piecewise` substitutes the Piecewise (2).
    """
    mA, mB = chamber_flows(orifice_area)
    Fp = pneumatic_force()
    return sp.Matrix([
        v,
        (Fp + F_e + F_friction) / P["m_L"],
        pressure_rate_A(mA),
        pressure_rate_B(mB),
        *[spool_rate(z[i], u_v[i]) for i in range(4)],
    ])


def plant_rhs_piecewise() -> sp.Matrix:
    """:func:`plant_rhs` with friction (2) substituted (for high-precision references)."""
    return plant_rhs(friction())


def chamber_air_mass(chamber: str, pA=P_A, pB=P_B, xp=x_p):
    """Air mass in a chamber by the ideal gas law, m = P V / (R T) (used by the mass balance check)."""
    if chamber == "A":
        return pA * P["A_A"] * chamber_volume_length("A", xp) / (P["R"] * P["T"])
    return pB * P["A_B"] * chamber_volume_length("B", xp) / (P["R"] * P["T"])


# ---------------------------------------------------------------------------- linear-model sources

def mpc1_model():
    """MPC1's nonlinear model (11) under assumptions (1)-(3) of Section 3.1.

    States ``[P_A, P_B, x_p, v]`` (order of (14a)), inputs ``[u_v1..u_v4, F_e]`` (14b),
    spool lag neglected (z = u_v), linear orifice area A_v = lambda_8 z + lambda_9,
    viscous friction only with the model coefficient C_v_hat and mass m_L_hat.

    Returns
    -------
    (x, u, f, g): sympy matrices; g is the output (15c) without the offsets.
    """
    xs = sp.Matrix([P_A, P_B, x_p, v])
    us = sp.Matrix([*u_v, F_e])
    mA, mB = chamber_flows(orifice_area_linear, openings=u_v)
    f = sp.Matrix([
        pressure_rate_A(mA),
        pressure_rate_B(mB),
        v,
        (pneumatic_force() + F_e - Cv_hat * v) / m_hat,
    ])
    g = sp.Matrix([x_p, (P_A + P_B) / 2])
    return xs, us, f, g


def mpc2_model():
    """MPC2's model from (1) with F_p = F_p,d, viscous friction only, eq. (18)."""
    xs = sp.Matrix([x_p, v])
    us = sp.Matrix([F_pd, F_e])
    f = sp.Matrix([v, (F_pd + F_e - Cv_hat * v) / m_hat])
    g = sp.Matrix([x_p])
    return xs, us, f, g


def mpc3_model():
    """MPC3's model: MPC2's with the first-order force lag (24), state (25)."""
    xs = sp.Matrix([x_p, v, F_p_sym])
    us = sp.Matrix([F_pd, F_e])
    f = sp.Matrix([v, (F_p_sym + F_e - Cv_hat * v) / m_hat, force_lag_rate()])
    g = sp.Matrix([x_p])
    return xs, us, f, g


# ---------------------------------------------------------------------------- (20)-(24)

def pressure_distributor(Fpd=F_pd):
    """Desired chamber pressures for a desired force, eq. (20): returns (P_A,d, P_B,d)."""
    AA, AB, Pa = P["A_A"], P["A_B"], P["P_atm"]
    Pmid = (P["P_s"] + P["P_atm"]) / 2
    PAd = (2 * Pmid + (AA / AB - 1) * Pa + Fpd / AB) / (AA / AB + 1)
    PBd = (2 * Pmid + (AB / AA - 1) * Pa - Fpd / AA) / (AB / AA + 1)
    return PAd, PBd


def operating_pressures():
    """Pressure operating point (16): eq. (20) at F_p,d = 0."""
    return pressure_distributor(sp.Integer(0))


e_sym, I_sym = sp.symbols("e I_e", real=True)


def pi_law(error=e_sym, integral=I_sym, mode: str = "error_integral"):
    """PI pressure law, eq. (21), with the bounded trapezoidal integral.

    ``integral`` is the trapezoidal error integral I = T_s/2 sum(e(n) + e(n-1)) [Pa s], so
    that phi = K_I,p I. (21) as printed bounds phi by Gamma (``mode='as_printed'``), but
    Table 1 gives Gamma in Pa s, the unit of I, so by default (``'error_integral'``)
    Gamma bounds I and the integral term is at most K_I,p Gamma.
    """
    G = P["Gamma"]
    if mode == "as_printed":
        return P["K_pp"] * error + sp.Min(G, sp.Max(P["K_Ip"] * integral, -G))
    if mode == "error_integral":
        return P["K_pp"] * error + P["K_Ip"] * sp.Min(G, sp.Max(integral, -G))
    raise ValueError(f"unknown PI integral-bound mode {mode!r}")


eps_sym = sp.Symbol("varepsilon", real=True)


def valve_distributor(eps=eps_sym):
    """Valve distributor Omega, eq. (22): one signed command to (charge, vent) commands."""
    return (sp.Piecewise((sp.Min(eps, 1), eps >= 0), (0, True)),
            sp.Piecewise((0, eps >= 0), (sp.Min(-eps, 1), True)))


Psi = sp.Symbol("Psi", positive=True)


def simplified_pressure_rates(PAd, PBd, pA=P_A, pB=P_B):
    """Simplified chamber dynamics, eq. (23): dP_j/dt = Psi K_p,p (P_j,d - P_j)."""
    return Psi * P["K_pp"] * (PAd - pA), Psi * P["K_pp"] * (PBd - pB)


def force_lag_rate(Fp=F_p_sym, Fpd=F_pd):
    """First-order pneumatic force model, eq. (24): dF_p/dt = kappa (F_p,d - F_p)."""
    return P["kappa"] * (Fpd - Fp)


def derive_force_lag():
    """Derive (24) from (3), (20) and (23): returns (dF_p/dt, kappa expression).

    Substituting (23) into the time derivative of (3) gives
    dF_p/dt = Psi K_p,p (F_p,d - F_p), so kappa = Psi K_p,p.
    """
    PAd, PBd = pressure_distributor()
    dPA, dPB = simplified_pressure_rates(PAd, PBd)
    dFp = sp.simplify(dPA * P["A_A"] - dPB * P["A_B"])
    kappa_expr = sp.simplify(dFp / (F_pd - pneumatic_force()))
    return dFp, kappa_expr


# ---------------------------------------------------------------------------- (26)-(27)

#: Reference position [m], velocity [m/s] and acceleration [m/s^2] of the linear controller.
x_pd, v_pd, a_pd = sp.symbols("x_pd v_pd a_pd", real=True)


def linear_laws():
    """The linear two-loop laws (26)-(27) as sympy expressions: ``(F_p,d, F_e)``.

    (26): ``F_p,d = m_L_hat a_d + C_v_hat v + K_P,c (x_d - x_p) + K_D,c (v_d - v)``

    (27): ``F_e = K_P,m (x_d - x_p) + K_D,m (v_d - v)``

    The feedforward uses the model mass ``m_L_hat`` (the text calls it the modelled inertial
    force; equal to m_L in the paper).
    """
    e = x_pd - x_p
    de = v_pd - v
    F_pd_law = m_hat * a_pd + Cv_hat * v + P["K_Pc"] * e + P["K_Dc"] * de
    F_e_law = P["K_Pm"] * e + P["K_Dm"] * de
    return F_pd_law, F_e_law


# ---------------------------------------------------------------------------- numeric substitution

def param_subs(p: Params, values: dict | None = None) -> dict:
    """Map every parameter symbol to its value in ``p`` (SI), for ``expr.subs``/``lambdify``.

    ``values`` gives controller-setting symbols by name (``K_Pc``, ``K_Dc``, ``K_Pm``,
    ``K_Dm``, ``kappa``) and the model mass and friction ``m_L_hat``, ``C_v_hat``.
    """
    subs = {P[n]: getattr(p, n) for n in PARAM_NAMES}
    for n, v in (values or {}).items():
        if n == "m_L_hat":
            subs[m_hat] = v
        elif n == "C_v_hat":
            subs[Cv_hat] = v
        else:
            subs[P[n]] = v
    return subs


@dataclass(frozen=True)
class Derivation:
    """Key symbolic results, for the report: the equation as text, LaTeX (Markdown) and
    presentation MathML (HTML), all printed by sympy from the same expression."""

    name: str
    equation: str
    latex: str
    mathml: str = ""


#: sympy's presentation-MathML printer keeps a time-derivative modifier in the name
#: (``<mi>Pdot</mi>``) where its LaTeX printer writes ``\dot{P}``; this puts the dot(s) over
#: the letter, as (4)-(8) print them.
_MODIFIER = re.compile(r"<mi>([A-Za-z])(ddot|dot)</mi>")
_DOTS = {"dot": "&#729;", "ddot": "&#168;"}


class _MathMLPrinter(MathMLPresentationPrinter):
    """sympy's presentation printer, with cases (2), (6), (7) typeset as a brace and a table
    of (value, condition) rows instead of sympy's ``piecewise(...)`` function form."""

    def _print_Piecewise(self, expr):
        row = self.dom.createElement("mrow")
        brace = self.dom.createElement("mo")
        brace.appendChild(self.dom.createTextNode("{"))
        row.appendChild(brace)
        table = self.dom.createElement("mtable")
        table.setAttribute("columnalign", "left")
        for value, cond in expr.args:
            tr = self.dom.createElement("mtr")
            for part in (value, None if cond is sp.true else cond):
                td = self.dom.createElement("mtd")
                if part is None:
                    txt = self.dom.createElement("mtext")
                    txt.appendChild(self.dom.createTextNode("otherwise"))
                    td.appendChild(txt)
                elif part is value:
                    td.appendChild(self._print(part))
                else:
                    txt = self.dom.createElement("mtext")
                    txt.appendChild(self.dom.createTextNode("if\u2002"))
                    td.appendChild(txt)
                    td.appendChild(self._print(part))
                tr.appendChild(td)
            table.appendChild(tr)
        row.appendChild(table)
        return row


def mathml(expr) -> str:
    """Presentation MathML of ``expr`` (without the enclosing ``<math>`` element)."""
    out = _MathMLPrinter().doprint(expr)
    # a plain <mover> (not accent="true"): Chromium then sets the dot clear above the letter
    return _MODIFIER.sub(lambda m: f"<mover><mi>{m.group(1)}</mi><mo>{_DOTS[m.group(2)]}</mo></mover>", out)


def key_equations() -> list[Derivation]:
    """The equations the report renders, each as LaTeX generated from the expressions here."""
    Fp = pneumatic_force()
    mA, mB = sp.symbols("mdot_A mdot_B")
    Av, Pu, Pd = sp.symbols("A_v P_u P_d", positive=True)
    zz = sp.Symbol("z", nonnegative=True)
    PAd, PBd = pressure_distributor()
    dFp, kap = derive_force_lag()
    items = [
        ("(1)", sp.Eq(sp.Symbol("m_L") * sp.Symbol("xddot_p"), sp.Symbol("F_p") + F_e + F_f)),
        ("(2)", sp.Eq(F_f, friction(v, sp.Symbol("F_p") + F_e))),
        ("(3)", sp.Eq(sp.Symbol("F_p"), Fp)),
        ("(4)", sp.Eq(sp.Symbol("Pdot_A"), pressure_rate_A(mA))),
        ("(5)", sp.Eq(sp.Symbol("Pdot_B"), pressure_rate_B(mB))),
        ("(6)", sp.Eq(sp.Symbol("mdot_v"), mass_flow(Av, Pu, Pd))),
        ("(7)", sp.Eq(Av, orifice_area(zz))),
        ("(8)", sp.Eq(sp.Symbol("zdot"), spool_rate(zz, sp.Symbol("u_v")))),
        ("(16a)", sp.Eq(sp.Symbol("P_A,op"), sp.simplify(PAd.subs(F_pd, 0)))),
        ("(20a)", sp.Eq(sp.Symbol("P_A,d"), PAd)),
        ("(20b)", sp.Eq(sp.Symbol("P_B,d"), PBd)),
        ("(21)", sp.Eq(sp.Symbol("u_j"), pi_law())),
        ("(24) derived", sp.Eq(sp.Symbol("Fdot_p"), dFp)),
        (r"\kappa", sp.Eq(P["kappa"], kap)),
    ]
    return [Derivation(n, str(eq), sp.latex(eq), mathml(eq)) for n, eq in items]
