"""Loop analysis with python-control around the operating point (16) (V3, V4, V5).

Every loop is a plant ``P: u -> y`` and a controller ``K: y -> u`` (positive-feedback form,
``u = K y``, the reference set to zero), both discrete-time at the controller's period. The
loop transfer broken at the plant input is ``L = -K P`` (negative-feedback convention of
:func:`control.stability_margins`). Multi-input loops are analysed *loop at a time*: channel
``i`` is broken with every other channel closed. Margins, disk margins and poles come from
python-control (``stability_margins``, ``disk_margins``, ``poles``); the closed-loop -3 dB
bandwidth (reference -> output) from ``control.bandwidth`` (see :func:`bandwidth` for the
discrete-time workaround).

Loops
-----
* **inner**: the PI pressure law (21) at ``Ts_pi`` on each chamber, through the valve
  distributor (22), around the full plant linearized at (16) (8 states, free load with viscous
  friction, spool lag (8)). The orifice (7) has a kink at z = 0, so it is replaced by a line:
  the *secant* A_v = A_v(1) z (nominal: the effective gain over the stroke of the spool) and the
  *steepest tangent* (worst-case gain). (22) sends a positive command to the charging valve
  and a negative one to the venting valve, so two linear plants exist: *extend* (A charging,
  B venting) and *retract* (A venting, B charging).
* **linear**: the outer PD laws (26)-(27) at ``Ts_linear`` on the payload with ``F_p = F_p,d``
  (the paper's design assumption), with the lag (24), and around the linearized full plant with
  the inner PI loop closed.
* **mpc1/2/3**: each MPC's unconstrained linear law (its equivalent LTI controller, state
  ``u_prev``; :meth:`hpea_analysis.control.mpc.MPC.unconstrained_law`) closed around its
  own model and around the linearized full plant (MPC1 on the sampled 8-state plant; MPC2/3 on
  the inner PI loop + plant, lifted to the MPC period with :func:`hpea_analysis.model.linear.lift`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
import sympy as sp

from hpea_analysis.model import linear as L
from hpea_analysis.model import symbolic as S
from hpea_analysis.checks import CheckResult
from hpea_analysis.constants import MPC_NAMES
from hpea_analysis.control.settings import LinearPDSettings, MPC2Settings, MPC3Settings, model_for
from hpea_analysis.params import TABLE1, Params

__all__ = ["bandwidth", "LoopRecord", "Loop", "loop_at_a_time", "analyze", "inner_loop_parts",
           "inner_closed_loop", "linear_controller_gains", "mpc_controller", "mpc_closed_loop_on_model",
           "build_loops", "loops_json", "LoopAnalysis", "loop_analysis", "loop_checks", "mpc1_gain_sweep", "GM_MIN_DB", "PM_MIN_DEG", "BW_RATIO_MIN",
           "BRANCHES", "ORIFICES"]

#: V4 thresholds (our engineering choice (*)).
GM_MIN_DB = 6.0
PM_MIN_DEG = 30.0
#: V5: the inner loop faster than the outer loop by at least this factor (*).
BW_RATIO_MIN = 3.0
BRANCHES = ("extend", "retract")
ORIFICES = ("secant", "tangent_max")


# ---------------------------------------------------------------------------- bandwidth

def bandwidth(sys, dbdrop: float = -3.0) -> float:
    """-3 dB bandwidth [rad/s] of a SISO system by :func:`control.bandwidth`.

    python-control 0.10.2 evaluates a discrete-time system at z = j w in its root search
    (fixed upstream in python-control PR #1212, not released), so a discrete system is first
    mapped exactly to continuous time by the bilinear substitution z = (1 + s T/2)/(1 - s T/2):
    H_c(j nu) = H(e^{j w T}) with nu = (2/T) tan(w T/2). ``control.bandwidth`` of H_c gives
    nu_b, and w_b = (2/T) arctan(nu_b T/2). Exact (a frequency warping, not an approximation).
    """
    if not sys.isdtime(strict=True):
        return float(control.bandwidth(sys, dbdrop))
    d = control.ss(sys)
    T = float(d.dt)
    A, B, C, D = (np.asarray(M, float) for M in (d.A, d.B, d.C, d.D))
    n = A.shape[0]
    I = np.eye(n)
    if n and np.min(np.abs(np.linalg.eigvals(A) + 1.0)) < 1e-12:
        raise ValueError("bilinear map undefined: a pole at z = -1")
    alpha = 2.0 / T
    if n:
        IpA_inv = np.linalg.inv(I + A)
        Ac = alpha * IpA_inv @ (A - I)
        Bc = IpA_inv @ B
        Cc = C @ (alpha * I - Ac)
        Dc = D - C @ IpA_inv @ B
        hc = control.ss(Ac, Bc, Cc, Dc)
    else:
        hc = control.ss([], [], [], D)
    nu = float(control.bandwidth(hc, dbdrop))
    if not math.isfinite(nu):
        return nu
    return float(2.0 / T * math.atan(nu * T / 2.0))


# ---------------------------------------------------------------------------- loops

@dataclass
class Loop:
    """A loop to analyse: plant ``P`` (u -> y), controller ``K`` (y -> u, u = K y), and the
    closed-loop reference responses ``T`` (reference -> y) for bandwidth and step plots."""

    name: str
    family: str
    plant: str
    P: control.StateSpace
    K: control.StateSpace
    T: control.StateSpace | None
    channels: tuple
    bw_output: int = 0  # output of T whose bandwidth is reported
    bw_input: int = 0
    notes: str = ""


@dataclass
class LoopRecord:
    """One analysed loop channel (a row of loops.json)."""

    loop: str
    family: str
    plant: str
    channel: str
    poles: list
    spectral_radius: float
    stable: bool
    gm_db: float
    pm_deg: float
    w_gc_rad_s: float
    w_pc_rad_s: float
    disk_margin: float
    disk_gm_db: float
    disk_pm_deg: float
    bandwidth_rad_s: float
    dt_s: float
    passes_margins: bool
    notes: str = ""

    def to_json(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["poles"] = [[float(np.real(z)), float(np.imag(z))] for z in self.poles]
        return d


def loop_at_a_time(P, K) -> list:
    """SISO loop transfers ``L_i`` broken at plant input i, every other channel closed.

    ``L = -K P`` (m x m); ``L_i`` is the (i, i) entry of ``feedback(L, diag(mask_i))`` where
    ``mask_i`` closes every channel but i.
    """
    Lm = -(K * P)
    m = Lm.ninputs
    out = []
    for i in range(m):
        if m == 1:
            out.append(Lm)
            continue
        mask = np.eye(m)
        mask[i, i] = 0.0
        Ti = control.feedback(Lm, control.ss([], [], [], mask, dt=Lm.dt), sign=-1)
        out.append(control.ss(Ti.A, Ti.B[:, [i]], Ti.C[[i], :], Ti.D[[i]][:, [i]], Lm.dt))
    return out


#: Frequency points (log-spaced up to 0.999 of the Nyquist frequency) for the margins.
N_OMEGA_MARGINS = 2000
#: ... in the report's quick mode (margins agree with the full grid to ~1e-3 deg, ~1 deg on the
#: unstable MPC1 loop on the plant where the phase wraps).
N_OMEGA_QUICK = 500


def _omega_grid(dt: float, n: int = 1500, lo: float = -2) -> np.ndarray:
    return np.logspace(lo, math.log10(0.999 * math.pi / dt), n)


def analyze(loop: Loop, n_omega: int | None = None) -> list[LoopRecord]:
    """Poles, margins, disk margins and closed-loop bandwidth of each channel of ``loop``.

    ``n_omega``: frequency points of the margin grid (default :data:`N_OMEGA_MARGINS`; the
    report's quick mode uses fewer).
    """
    n_omega = N_OMEGA_MARGINS if n_omega is None else int(n_omega)
    cl = control.feedback(loop.P, loop.K, sign=+1)
    poles = np.asarray(cl.poles())
    rho = float(np.max(np.abs(poles))) if poles.size else 0.0
    stable = rho < 1.0
    bw = float("nan")
    if loop.T is not None:
        bw = bandwidth(control.ss(loop.T.A, loop.T.B[:, [loop.bw_input]], loop.T.C[[loop.bw_output], :],
                                  loop.T.D[[loop.bw_output]][:, [loop.bw_input]], loop.T.dt))
    omega = _omega_grid(loop.P.dt, max(n_omega * 3 // 4, 200))
    omega_m = _omega_grid(loop.P.dt, n_omega, lo=-3)
    recs = []
    for ch, Li in zip(loop.channels, loop_at_a_time(loop.P, loop.K)):
        # 'frd' method on a dense grid: the 'poly' method is ill-conditioned for these
        # discrete loops (poles near z = 1) and python-control would fall back with a warning
        gm, pm, _, wpc, wgc, _ = control.stability_margins(control.frd(Li, omega_m, smooth=True))
        dm, dgm, dpm = control.disk_margins(Li, omega)
        gm_db = 20.0 * math.log10(gm) if (gm is not None and math.isfinite(gm) and gm > 0) else float("inf")
        pm = float(pm) if pm is not None else float("inf")
        ok = bool(stable and gm_db >= GM_MIN_DB and pm >= PM_MIN_DEG)
        recs.append(LoopRecord(loop.name, loop.family, loop.plant, ch, poles.tolist(), rho, bool(stable),
                               float(gm_db), pm, float(wgc), float(wpc), float(dm), float(dgm), float(dpm),
                               bw, float(loop.P.dt), ok, loop.notes))
    return recs


# ---------------------------------------------------------------------------- building blocks

def _static(D, dt, inputs=None, outputs=None, name=None):
    D = np.atleast_2d(np.asarray(D, float))
    return control.ss([], [], [], D, dt=dt, inputs=inputs, outputs=outputs, name=name)


def _pi_gains(p: Params):
    """dK/de and dK/dI of the PI law (21) in its linear region (integral inside +/-Gamma)."""
    law = S.pi_law(mode=p.gamma_mode)
    subs = S.param_subs(p) | {S.e_sym: 0, S.I_sym: 0}
    kp = float(sp.diff(law, S.e_sym).subs(subs))
    ki = float(sp.diff(law, S.I_sym).subs(subs))
    return kp, ki


def _distributor_gains(p: Params):
    """dP_A,d/dF_p,d and dP_B,d/dF_p,d of the pressure distributor (20)."""
    PAd, PBd = S.pressure_distributor()
    subs = S.param_subs(p)
    return float(sp.diff(PAd, S.F_pd).subs(subs)), float(sp.diff(PBd, S.F_pd).subs(subs))


def _omega_matrix(branch: str) -> np.ndarray:
    """Linearization of the valve distributor (22): [u_v1..u_v4] = M [u_A, u_B].

    extend: u_A > 0 opens valve 1, u_B < 0 opens valve 4 (u_v4 = -u_B); retract: u_A < 0
    opens valve 2 (u_v2 = -u_A), u_B > 0 opens valve 3.
    """
    M = np.zeros((4, 2))
    if branch == "extend":
        M[0, 0], M[3, 1] = 1.0, -1.0
    elif branch == "retract":
        M[1, 0], M[2, 1] = -1.0, 1.0
    else:
        raise ValueError(f"branch must be one of {BRANCHES}, got {branch!r}")
    return M


def _plant_without_position(lin: L.PlantLinearization):
    """The linearized plant minus the x_p state when nothing depends on x_p (true at v_op = 0).

    Keeps the inner pressure loop free of the position integrator it cannot see.
    """
    if np.any(lin.Ac[:, 0] != 0.0):
        raise ValueError("x_p enters the linearized dynamics; cannot drop it")
    keep = slice(1, None)
    return control.ss(lin.Ac[keep, keep], lin.Bc[keep], lin.Cc[:, keep], lin.Dc,
                      inputs=list(S.INPUT_NAMES), outputs=list(L.PLANT_OUTPUT_NAMES))


def inner_loop_parts(p: Params, branch: str = "extend", orifice: str = "secant",
                     keep_position: bool = False):
    """Plant pieces of the inner loop at ``Ts_pi``: the sampled plant, (22), PI (21), (20).

    Returns
    -------
    dict with ``plant`` (ZOH-sampled linearized plant), ``omega``, ``pi`` (discrete TF of (21)
    with the trapezoidal integral, ``K_pp + K_Ip T/2 (z+1)/(z-1)``), ``dist`` gains and the
    linearization ``lin``.
    """
    Ts = p.Ts_pi
    lin = L.linearize_plant(p, orifice=orifice)
    cont = lin.continuous() if keep_position else _plant_without_position(lin)
    plant = control.sample_system(cont, Ts, method="zoh", name="plant")
    kp, ki = _pi_gains(p)
    pi = control.tf([kp + ki * Ts / 2, -kp + ki * Ts / 2], [1.0, -1.0], Ts)
    return {"plant": plant, "omega": _omega_matrix(branch), "pi": pi, "kp": kp, "ki": ki,
            "dist": _distributor_gains(p), "lin": lin}


def inner_closed_loop(p: Params, branch: str = "extend", orifice: str = "secant",
                      keep_position: bool = True) -> control.StateSpace:
    """Closed inner loop at ``Ts_pi``: inputs [F_p,d, F_e] -> outputs [x_p, v, F_p, P_A, P_B]."""
    parts = inner_loop_parts(p, branch, orifice, keep_position=keep_position)
    Ts = p.Ts_pi
    gA, gB = parts["dist"]
    plant = parts["plant"]
    omega = _static(parts["omega"], Ts, inputs=["u_A", "u_B"], outputs=["u_v1", "u_v2", "u_v3", "u_v4"],
                    name="omega")
    err = _static([[gA, -1.0, 0.0], [gB, 0.0, -1.0]], Ts, inputs=["F_pd", "P_A", "P_B"],
                  outputs=["e_A", "e_B"], name="err")
    piA = control.ss(parts["pi"], inputs=["e_A"], outputs=["u_A"], name="piA")
    piB = control.ss(parts["pi"], inputs=["e_B"], outputs=["u_B"], name="piB")
    outs = (["x_p"] if keep_position else []) + ["v", "F_p", "P_A", "P_B"]
    return control.interconnect([plant, omega, err, piA, piB], inplist=["F_pd", "F_e"], outlist=outs,
                                inputs=["F_pd", "F_e"], outputs=outs,
                                name=f"inner_{branch}_{orifice}", check_unused=False)


def _inner_loop(p: Params, branch: str, orifice: str) -> Loop:
    parts = inner_loop_parts(p, branch, orifice, keep_position=False)
    Ts = p.Ts_pi
    plant = parts["plant"]
    iPA, iPB = plant.output_labels.index("P_A"), plant.output_labels.index("P_B")
    M5 = np.zeros((5, 2))
    M5[:4] = parts["omega"]
    P = control.ss(plant.A, plant.B @ M5, plant.C[[iPA, iPB], :], np.zeros((2, 2)), Ts)
    pi_ss = control.ss(parts["pi"])
    K = control.append(-pi_ss, -pi_ss)
    T = inner_closed_loop(p, branch, orifice, keep_position=False)
    return Loop(f"inner/{branch}/{orifice}", "inner", f"full plant ({branch}, {orifice} orifice)",
                P, K, T, ("u_A", "u_B"), bw_output=T.output_labels.index("F_p"), bw_input=0,
                notes="bandwidth: F_p,d -> F_p")


def linear_controller_gains(p: Params):
    """Gains of (26)-(27) from their sympy form: u = K_y [x_p, v] + K_r x_d (v_d = a_d = 0)."""
    from hpea_analysis.control.linear_pd import linear_laws, x_pd

    F_pd, F_e = linear_laws()
    subs = S.param_subs(p, LinearPDSettings().symbol_values(p))
    u = sp.Matrix([F_pd, F_e])
    Ky = np.array(u.jacobian([S.x_p, S.v]).subs(subs), dtype=float)
    Kr = np.array(u.jacobian([x_pd]).subs(subs), dtype=float)
    return Ky, Kr


def _true_payload(p: Params, lag: bool) -> dict:
    """Model arguments whose 'model' mass and friction are the plant's own (payload plant)."""
    return {"m_L_hat": p.m_L, "C_v_hat": p.C_v, **({"kappa": MPC3Settings().kappa} if lag else {})}


def _payload_plant(p: Params, Ts: float, lag: bool) -> control.StateSpace:
    """Payload (1) with viscous friction C_v (plant value), F_p = F_p,d or the lag (24); ZOH."""
    m = (L.mpc3_model if lag else L.mpc2_model)(p, Ts=Ts, **_true_payload(p, lag))
    n = m.Ac.shape[0]
    cont = control.ss(m.Ac, m.Bc, np.eye(n)[:2], np.zeros((2, 2)))
    return control.sample_system(cont, Ts, method="zoh")


def _linear_loops(p: Params) -> list[Loop]:
    Ts = LinearPDSettings().Ts
    Ky, Kr = linear_controller_gains(p)
    K = _static(Ky, Ts)
    Krs = _static(Kr, Ts)
    loops = []
    plants = [("payload", "payload, F_p = F_p,d", _payload_plant(p, Ts, lag=False)),
              ("lag24", "payload + force lag (24)", _payload_plant(p, Ts, lag=True))]
    for br in BRANCHES:
        inner = inner_closed_loop(p, br, "secant")
        sel = [inner.output_labels.index("x_p"), inner.output_labels.index("v")]
        Pfull = control.ss(inner.A, inner.B, inner.C[sel, :], inner.D[sel, :], inner.dt)
        plants.append((f"full/{br}", f"full plant + inner PI ({br}, secant)", Pfull))
    if abs(p.Ts_pi - Ts) > 1e-15:
        plants = plants[:2]  # the full plant loops need the inner loop at the same period
    for tag, desc, P in plants:
        T = control.feedback(P, K, sign=+1) * Krs
        loops.append(Loop(f"linear/{tag}", "linear", desc, P, K, T, ("F_pd", "F_e"),
                          notes="bandwidth: x_d -> x_p (v_d = a_d = 0)"))
    return loops


def mpc_controller(law, model: L.LinearModel, with_reference: bool = False):
    """The MPC's unconstrained law as an LTI system with state u_prev.

    ``u(k) = K_x x(k) + K_r r_stack + K_u u(k-1)``: A = K_u, B = K_x, C = K_u, D = K_x (input x).
    With ``with_reference`` the input is the constant reference r (r_stack = [r, ..., r]).
    """
    Ku = np.asarray(law.K_u, float)
    if with_reference:
        ny = model.C.shape[0]
        Kr = np.asarray(law.K_r, float)
        N = Kr.shape[1] // ny
        Kx = Kr.reshape(Kr.shape[0], N, ny).sum(axis=1)
    else:
        Kx = np.asarray(law.K_x, float)
    return control.ss(Ku, Kx, Ku, Kx, model.Ts)


def mpc_closed_loop_on_model(law, model: L.LinearModel) -> control.StateSpace:
    """Unconstrained MPC closed around its own model (state feedback): x -> u -> x."""
    n = model.A.shape[0]
    P = control.ss(model.A, model.B, np.eye(n), np.zeros((n, model.B.shape[1])), model.Ts)
    return control.feedback(P, mpc_controller(law, model), sign=+1)


def _mpc_loops(p: Params) -> tuple[list[Loop], dict]:
    try:
        from hpea_analysis.control.mpc import build_mpc
    except ImportError as exc:  # reported, not hidden
        return [], {"available": False, "reason": str(exc)}
    loops = []
    info = {"available": True}
    n_lift = int(round(MPC2Settings().Ts / p.Ts_pi))
    for name in MPC_NAMES:
        model = model_for(name, p)
        mpc = build_mpc(name, p)
        law = mpc.unconstrained_law()
        K = mpc_controller(law, model)
        Kr = mpc_controller(law, model, with_reference=True)
        n, m = model.A.shape[0], model.B.shape[1]
        x_idx = list(model.state_names).index("dx_p" if name == "mpc1" else "x_p")
        chans = tuple(model.input_names)
        Pown = control.ss(model.A, model.B, np.eye(n), np.zeros((n, m)), model.Ts)
        plants = [("own", "own model", Pown)]
        if name == "mpc1":
            for orf in ORIFICES:
                Pd = L.linearize_plant(p, orifice=orf).sampled(model.Ts)
                order = [list(Pd.output_labels).index(s) for s in ("P_A", "P_B", "x_p", "v")]
                plants.append((f"full/{orf}", f"full plant ({orf} orifice)",
                               control.ss(Pd.A, Pd.B, Pd.C[order, :], Pd.D[order, :], Pd.dt)))
        else:
            for br in BRANCHES:
                inner = L.lift(inner_closed_loop(p, br, "secant"), n_lift)
                names = ("x_p", "v") + (("F_p",) if name == "mpc3" else ())
                sel = [inner.output_labels.index(s) for s in names]
                plants.append((f"full/{br}", f"full plant + inner PI ({br}, secant), lifted",
                               control.ss(inner.A, inner.B, inner.C[sel, :], inner.D[sel, :], inner.dt)))
        for tag, desc, P in plants:
            T = control.feedback(P, K, sign=+1) * Kr
            loops.append(Loop(f"{name}/{tag}", name, desc, P, K, T, chans, bw_output=x_idx, bw_input=0,
                              notes="bandwidth: x_d -> x_p (constant reference over the horizon)"))
    return loops, info


def mpc1_gain_sweep(p: Params = TABLE1, factors=(10.101, 4.0, 2.0724, 1.5, 1.0, 0.5)) -> list[dict]:
    """Spectral radius of MPC1's unconstrained law on the linearized plant vs the plant's valve
    gain (orifice slope = factor x the secant A_v(1) of (7); factor lambda_8/secant = 10.1 is
    the gain MPC1's model assumes, 2.07 the steepest tangent)."""
    from hpea_analysis.control.mpc import build_mpc

    m = model_for("mpc1", p)
    K = mpc_controller(build_mpc("mpc1", p).unconstrained_law(), m)
    sec = L.orifice_gains(p)["secant_m2"]
    out = []
    for f in factors:
        Pd = L.linearize_plant(p, orifice=f * sec).sampled(m.Ts)
        order = [list(Pd.output_labels).index(s) for s in ("P_A", "P_B", "x_p", "v")]
        Pm = control.ss(Pd.A, Pd.B, Pd.C[order, :], Pd.D[order, :], Pd.dt)
        ev = np.asarray(control.feedback(Pm, K, sign=+1).poles())
        i = int(np.argmax(np.abs(ev)))
        out.append({"slope_over_secant": f, "slope_m2": f * sec, "spectral_radius": float(abs(ev[i])),
                    "dominant_pole_freq_rad_s": float(abs(np.angle(ev[i])) / m.Ts)})
    return out


def build_loops(p: Params = TABLE1, quick: bool = False) -> tuple[list[Loop], dict]:
    """Every loop of the analysis (see the module docstring).

    ``quick``: the nominal variants only (secant orifice; extend branch for the outer loops).
    """
    orifices = ORIFICES[:1] if quick else ORIFICES
    loops = [_inner_loop(p, br, orf) for orf in orifices for br in BRANCHES]
    loops += _linear_loops(p)
    ml, info = _mpc_loops(p)
    loops += ml
    if quick:
        loops = [lp for lp in loops if "retract" not in lp.name or lp.family == "inner"]
        loops = [lp for lp in loops if "tangent" not in lp.name]
    return loops, info


def loops_json(records: list[LoopRecord], info: dict, p: Params) -> dict:
    from hpea_analysis.params import params_hash

    return {"params_sha256": params_hash(p),
            "thresholds": {"gm_min_db": GM_MIN_DB, "pm_min_deg": PM_MIN_DEG, "bw_ratio_min": BW_RATIO_MIN},
            "mpc_laws": info,
            "loops": [r.to_json() for r in records]}


def _bw_ratio(records):
    """V5: nominal inner-loop force bandwidth over each outer loop's bandwidth on the full plant."""
    inner = {r.loop: r.bandwidth_rad_s for r in records if r.family == "inner"}
    bw_in = min(inner.get("inner/extend/secant", np.nan), inner.get("inner/retract/secant", np.nan))
    outer = {}
    for r in records:  # two-loop controllers only: MPC1 has no inner loop
        if r.family in ("linear", "mpc2", "mpc3") and "/full" in r.loop:
            outer[r.loop] = r.bandwidth_rad_s
    ratios = {k: bw_in / v for k, v in outer.items() if v and math.isfinite(v)}
    return bw_in, outer, ratios


# ---------------------------------------------------------------------------- verdicts (V3-V5)

@dataclass(frozen=True)
class LoopAnalysis:
    """Everything the loop analysis finds: the loops, one record per loop and channel, the MPC1
    valve-gain sweep, the bandwidth ratios (V5) and the verdicts V3, V4, V5.

    Attributes
    ----------
    loops : list[Loop]
        The loops of :func:`build_loops`.
    info : dict
        What :func:`build_loops` reports on the MPC laws (``available``, ``reason``, ...).
    records : list[LoopRecord]
        :func:`analyze` of every loop.
    mpc1_sweep : list[dict]
        :func:`mpc1_gain_sweep` (empty when the MPC laws are unavailable).
    inner_bw_rad_s : float
        Nominal inner-loop force bandwidth [rad/s].
    outer_bw_rad_s : dict[str, float]
        Bandwidth of each two-loop controller's outer loop on the full plant [rad/s].
    bw_ratios : dict[str, float]
        Inner over outer bandwidth [-] (V5).
    orifice : dict
        :func:`hpea_analysis.model.linear.orifice_gains` at the parameters.
    x_op : list[float]
        State of the linearized full plant at (16).
    checks : list[CheckResult]
        V3, V4, V5.
    """

    loops: list
    info: dict
    records: list
    mpc1_sweep: list
    inner_bw_rad_s: float
    outer_bw_rad_s: dict
    bw_ratios: dict
    orifice: dict
    x_op: list
    checks: list = field(default_factory=list)

    @property
    def all_stable(self) -> bool:
        """Every loop's closed-loop poles inside the unit circle."""
        return all(r.stable for r in self.records)


def _loop_verdicts(records, info, ratios, bw_in, outer) -> list[CheckResult]:
    """V3 (closed-loop poles), V4 (margins), V5 (bandwidth ratio) from the loop records."""
    v3 = [r for r in records if r.family.startswith("mpc") or r.family in ("linear", "inner")]
    worst_rho = max((r.spectral_radius for r in v3), default=float("nan"))
    return [
        CheckResult("V3", "closed-loop poles of every loop (MPC laws on own model and full plant, inner, linear)",
                    worst_rho, "all inside the unit circle (max abs < 1)", all(r.stable for r in v3) and bool(v3)
                    and info.get("available", False),
                    "tests/test_analysis.py::test_mpc_unconstrained_loops_stable_on_own_model",
                    details={r.loop: r.spectral_radius for r in v3}),
        CheckResult("V4", "gain and phase margins, loop at a time", float(min(
            (min(r.gm_db, 1e9) for r in records), default=float("nan"))),
                    f"GM >= {GM_MIN_DB:g} dB, PM >= {PM_MIN_DEG:g} deg (*)", all(r.passes_margins for r in records),
                    "tests/test_analysis.py::test_margins_match_independent_frequency_response",
                    own_threshold=True,
                    details={f"{r.loop}|{r.channel}": [r.gm_db, r.pm_deg] for r in records}),
        CheckResult("V5", "inner loop bandwidth / outer loop bandwidth", float(min(ratios.values(), default=float("nan"))),
                    f">= {BW_RATIO_MIN:g} (*)", bool(ratios) and all(v >= BW_RATIO_MIN for v in ratios.values()),
                    "tests/test_analysis.py::test_bandwidth_matches_independent_evaluation", own_threshold=True,
                    details={"inner_bw_rad_s": bw_in, "outer_bw_rad_s": outer}),
    ]


def loop_analysis(p: Params = TABLE1, quick: bool = True) -> LoopAnalysis:
    """Build and analyze every loop around (16) and decide V3, V4 and V5.

    Parameters
    ----------
    p : Params
        Parameter set.
    quick : bool
        The nominal loop variants only and a coarser frequency grid (:func:`build_loops`,
        :data:`N_OMEGA_QUICK`), as the quick report.
    """
    loops, info = build_loops(p, quick=quick)
    n_omega = N_OMEGA_QUICK if quick else N_OMEGA_MARGINS
    records = [r for lp in loops for r in analyze(lp, n_omega)]
    bw_in, outer, ratios = _bw_ratio(records)
    lin = L.linearize_plant(p)
    og = L.orifice_gains(p)
    sweep = mpc1_gain_sweep(p) if info.get("available") else []
    return LoopAnalysis(loops=loops, info=info, records=records, mpc1_sweep=sweep, inner_bw_rad_s=bw_in,
                        outer_bw_rad_s=outer, bw_ratios=ratios, orifice=og, x_op=lin.x_op.tolist(),
                        checks=_loop_verdicts(records, info, ratios, bw_in, outer))


def loop_checks(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V3, V4, V5 as the report's loop section records them (:func:`loop_analysis`)."""
    return loop_analysis(p, quick).checks
