"""Each controller's own settings (Table 1, Table 2, Section 4) and their TOML tables.

Every field carries its unit, its source and a one-line description in its dataclass metadata,
as :class:`~hpea_analysis.params.Params` does, and is validated when the settings are made. A
parameter file holds the plant's physics at the top level (or under any table not named after
a controller) and each controller's settings in a table named after it::

    m_L = 12.0            # plant (Params)

    [mpc2]                # MPC2Settings
    N_p = 10
    Q = [2e6]

    backend = "daqp"      # the QP solver behind the guard (default "piqp")

    [linear]              # LinearPDSettings
    K_Pc = 2500.0

:func:`hpea_analysis.control.config.load_config` reads such a file (above the registry, which
knows every controller's settings class; this module knows only the built-in ones).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any, Mapping

from hpea_analysis.constants import BACKENDS, FORMULATIONS
from hpea_analysis.control.base import CONTROLLER_NAMES
from hpea_analysis.params import (CHOICE, FINITE, NONNEG, POSINT, TABLE1, ParameterError, Params, _is_real, param_table,
                                  check_field, check_period, param_field as _p)

__all__ = ["MPC1Settings", "MPC2Settings", "MPC3Settings", "LinearPDSettings", "OFMPCSettings",
           "SETTINGS_CLASSES", "OWN_SETTINGS_CLASSES",
           "settings_from_mapping",
           "settings_table", "default_settings_for", "model_for", "nominal_model_settings"]

_CV_HAT = ("C_v_hat_factor", 0.8, "1", "Section 4", "model friction C_v_hat = factor * C_v")
_ML_HAT = ("m_L_hat_factor", 1.0, "1", "choice", "model mass m_L_hat = factor * m_L (paper: exact)")
#: The ``backend`` field of each MPC: the QP solver behind the guard. TOML key
#: ``backend`` in the controller's table (``[mpc2] backend = "daqp"``), ``hpea simulate --solver``
#: on the command line. Named ``backend`` (not ``solver``) because ``solver`` already names the
#: PIQP or DAQP settings of :class:`hpea_analysis.control.mpc.MPCSettings`.
_BACKEND = ("backend", BACKENDS[0], "-", "choice",
            f"QP backend behind the guard, one of {', '.join(BACKENDS)}")
#: The ``formulation`` field of each MPC: the condensed (dense) QP, the sparse
#: (stage-wise) one, or "auto" (sparse from a horizon per controller,
#: :data:`hpea_analysis.control.mpc.AUTO_SPARSE_FROM_N_P`; condensed at Table 1's N_p = 15).
_FORMULATION = ("formulation", FORMULATIONS[0], "-", "choice",
                "QP formulation: auto, condensed (cost ~N_p^3) or sparse (~N_p; backend piqp)")


class _Settings:
    """Shared behaviour: validation with the table name, model factors, dict form."""

    table: str = ""
    #: The controller commands F_p,d through the inner PI pressure loop (20)-(22).
    uses_pi: bool = False

    def __post_init__(self):
        for f in fields(self):
            try:
                check_field(f, getattr(self, f.name))
            except ParameterError as exc:
                raise ParameterError(f"[{self.table}] {exc}") from None
        self._check()

    def _check(self) -> None:
        """Cross-field checks of a subclass."""

    def m_L_hat(self, params: Params) -> float:
        """Model mass [kg]: ``m_L_hat_factor * m_L``."""
        return self.m_L_hat_factor * params.m_L

    def C_v_hat(self, params: Params) -> float:
        """Model viscous friction [N s/m]: ``C_v_hat_factor * C_v`` (Section 4: 0.8 C_v)."""
        return self.C_v_hat_factor * params.C_v

    def symbol_values(self, params: Params) -> dict[str, float]:
        """Values of this controller's symbols in :mod:`hpea_analysis.model.symbolic` (the PD
        gains, kappa, the model mass and friction), for ``param_subs(p, values)``."""
        out = {n: getattr(self, n) for n in ("K_Pc", "K_Dc", "K_Pm", "K_Dm", "kappa") if hasattr(self, n)}
        out["m_L_hat"] = self.m_L_hat(params)
        out["C_v_hat"] = self.C_v_hat(params)
        return out

    def check_against(self, params: Params) -> None:
        """Checks that need the plant: the period is a whole multiple of the plant step and,
        for a controller behind the inner PI loop, not shorter than its period ``Ts_pi`` (a
        force command faster than the loop that delivers it would be dropped unseen)."""
        check_period("Ts", self.Ts, params.dt_plant, f"[{self.table}] ")
        if self.uses_pi and self.Ts < params.Ts_pi * (1.0 - 1e-9):
            raise ParameterError(
                f"[{self.table}] Ts = {self.Ts!r} s is shorter than the inner PI loop's period "
                f"Ts_pi = {params.Ts_pi!r} s: the force commands between PI samples would never "
                "reach the valves")

    def replace(self, **changes):
        """Copy with fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in fields(self)}


@dataclass(frozen=True)
class MPC1Settings(_Settings):
    """MPC1 (Section 3.1): valves and F_e commanded directly, eqs. (14)-(17)."""

    table = "mpc1"
    #: ``hpea tune`` search space: field -> (lower, upper, scale), one per element of a
    #: tuple field; scale "log" (a weight spanning decades), "linear" (holds Table 1's 0) or "int".
    #: N_p <= 15: MPC1's QP (5 N_p variables, dense) has p99 2.4-2.8 ms at N_p = 15 (README,
    #: `make bench`) and grows about as N_p^3, so N_p = 20 (x2.4) would exceed V18's 0.5 T_s = 5 ms.
    tunable = {"Q": ((1e2, 1e7, "log"), (1e-6, 1.0, "log")),
               "R1": ((1e-2, 1e2, "log"),) * 4 + ((1e-5, 1e-1, "log"),),
               "R2": ((0.0, 1.0, "linear"),) * 4 + ((0.0, 1e-2, "linear"),),
               "N_p": (5, 15, "int")}
    Ts: float = _p(0.01, "s", "Table 2", "MPC sampling period")
    N_p: int = _p(15, "samples", "Table 1", "prediction horizon", POSINT)
    Q: tuple = _p((1e4, 1e-3), "[1/m^2, 1/Pa^2]", "Table 1", "output weight diag", NONNEG, length=2)
    R1: tuple = _p((1.0, 1.0, 1.0, 1.0, 1e-3), "[1,1,1,1,1/N^2]", "Table 1", "input weight diag",
                   NONNEG, length=5)
    R2: tuple = _p((0.0, 0.0, 0.0, 0.0, 0.0), "[1,1,1,1,1/N^2]", "Table 1",
                   "input-rate weight diag (Table 1: 0)", NONNEG, length=5)
    C_v_hat_factor: float = _p(*_CV_HAT[1:])
    m_L_hat_factor: float = _p(*_ML_HAT[1:])
    backend: str = _p(*_BACKEND[1:], CHOICE, choices=BACKENDS)
    formulation: str = _p(*_FORMULATION[1:], CHOICE, choices=FORMULATIONS)

    def model_args(self, params: Params) -> dict[str, float]:
        """Keyword arguments of :func:`hpea_analysis.model.linear.mpc1_model`."""
        return {"Ts": self.Ts, "m_L_hat": self.m_L_hat(params), "C_v_hat": self.C_v_hat(params)}


@dataclass(frozen=True)
class MPC2Settings(_Settings):
    """MPC2 (Section 3.2): F_p,d and F_e on the payload model, rate bounds (19)."""

    table = "mpc2"
    uses_pi = True
    #: ``hpea tune`` search space (see :attr:`MPC1Settings.tunable`); K_pp, K_Ip are the PI gains
    #: of (21) (:class:`~hpea_analysis.params.Params` fields, the inner loop of this controller).
    #: N_p <= 30: the QP has 2 N_p variables; at N_p = 15 the p99 is 227-257 us (README), at 30
    #: about 8x that (~2 ms), inside V18's 0.5 T_s = 5 ms.
    tunable = {"Q": ((1e4, 1e8, "log"),), "R1": ((1e-3, 10.0, "log"), (1e-2, 50.0, "log")),
               "R2": ((1e-3, 10.0, "log"), (0.0, 1.0, "linear")), "N_p": (5, 30, "int"),
               "K_pp": (1e-5, 2.5e-4, "log"), "K_Ip": (5e-5, 5e-3, "log")}
    Ts: float = _p(0.01, "s", "Table 2", "MPC sampling period")
    N_p: int = _p(15, "samples", "Table 1", "prediction horizon", POSINT)
    Q: tuple = _p((1e6,), "1/m^2", "Table 1", "output weight", NONNEG, length=1)
    R1: tuple = _p((0.1, 0.5), "1/N^2", "Table 1", "input weight diag", NONNEG, length=2)
    R2: tuple = _p((0.1, 0.0), "1/N^2", "Table 1", "input-rate weight diag", NONNEG, length=2)
    du_min: tuple = _p((-30.0, -60.0), "N", "Table 1", "rate bound, lower (19)", FINITE, length=2)
    du_max: tuple = _p((30.0, 60.0), "N", "Table 1", "rate bound, upper (19)", FINITE, length=2)
    C_v_hat_factor: float = _p(*_CV_HAT[1:])
    m_L_hat_factor: float = _p(*_ML_HAT[1:])
    backend: str = _p(*_BACKEND[1:], CHOICE, choices=BACKENDS)
    formulation: str = _p(*_FORMULATION[1:], CHOICE, choices=FORMULATIONS)

    def _check(self) -> None:
        for a, b in zip(self.du_min, self.du_max):
            if not a < 0 < b:
                raise ParameterError(
                    f"[mpc2] du_min = {list(self.du_min)!r} and du_max = {list(self.du_max)!r}"
                    " must satisfy du_min < 0 < du_max element-wise")

    def model_args(self, params: Params) -> dict[str, float]:
        """Keyword arguments of :func:`hpea_analysis.model.linear.mpc2_model`."""
        return {"Ts": self.Ts, "m_L_hat": self.m_L_hat(params), "C_v_hat": self.C_v_hat(params)}


@dataclass(frozen=True)
class MPC3Settings(_Settings):
    """MPC3 (Section 3.3): MPC2's model with the first-order force lag (24)."""

    table = "mpc3"
    uses_pi = True
    #: ``hpea tune`` search space: MPC2's (same QP size, :attr:`MPC2Settings.tunable`) and kappa
    #: of the force lag (24) [1/s].
    tunable = {"Q": ((1e4, 1e8, "log"),), "R1": ((1e-3, 10.0, "log"), (1e-2, 50.0, "log")),
               "R2": ((1e-3, 10.0, "log"), (0.0, 1.0, "linear")), "N_p": (5, 30, "int"),
               "kappa": (10.0, 500.0, "log"), "K_pp": (1e-5, 2.5e-4, "log"),
               "K_Ip": (5e-5, 5e-3, "log")}
    Ts: float = _p(0.01, "s", "Table 2", "MPC sampling period")
    N_p: int = _p(15, "samples", "Table 1", "prediction horizon", POSINT)
    Q: tuple = _p((1e6,), "1/m^2", "Table 1", "output weight", NONNEG, length=1)
    R1: tuple = _p((0.1, 0.5), "1/N^2", "Table 1", "input weight diag", NONNEG, length=2)
    R2: tuple = _p((0.1, 0.0), "1/N^2", "Table 1", "input-rate weight diag", NONNEG, length=2)
    kappa: float = _p(70.0, "1/s", "Table 1", "pneumatic force time constant inverse, eq. (24)")
    C_v_hat_factor: float = _p(*_CV_HAT[1:])
    m_L_hat_factor: float = _p(*_ML_HAT[1:])
    backend: str = _p(*_BACKEND[1:], CHOICE, choices=BACKENDS)
    formulation: str = _p(*_FORMULATION[1:], CHOICE, choices=FORMULATIONS)

    def model_args(self, params: Params) -> dict[str, float]:
        """Keyword arguments of :func:`hpea_analysis.model.linear.mpc3_model`."""
        return {"Ts": self.Ts, "m_L_hat": self.m_L_hat(params), "C_v_hat": self.C_v_hat(params),
                "kappa": self.kappa}


@dataclass(frozen=True)
class LinearPDSettings(_Settings):
    """The linear two-loop controller, eqs. (26)-(27) (Section 3.4)."""

    table = "linear"
    uses_pi = True
    #: ``hpea tune`` search space: the PD gains of (26)-(27) a decade either side of Table 1, and
    #: the PI gains of (21) (:class:`~hpea_analysis.params.Params` fields, its inner loop).
    tunable = {"K_Pc": (200.0, 2e4, "log"), "K_Dc": (3.0, 300.0, "log"),
               "K_Pm": (50.0, 5e3, "log"), "K_Dm": (5.0, 500.0, "log"),
               "K_pp": (1e-5, 2.5e-4, "log"), "K_Ip": (5e-5, 5e-3, "log")}
    Ts: float = _p(0.001, "s", "Table 2", "sampling period of the linear controller")
    K_Pc: float = _p(2000.0, "N/m", "Table 1", "pneumatic PD proportional gain, eq. (26)", NONNEG)
    K_Dc: float = _p(30.0, "N s/m", "Table 1", "pneumatic PD derivative gain, eq. (26)", NONNEG)
    K_Pm: float = _p(500.0, "N/m", "Table 1", "motor PD proportional gain, eq. (27)", NONNEG)
    K_Dm: float = _p(50.0, "N s/m", "Table 1", "motor PD derivative gain, eq. (27)", NONNEG)
    C_v_hat_factor: float = _p(*_CV_HAT[1:])
    m_L_hat_factor: float = _p(*_ML_HAT[1:])



@dataclass(frozen=True)
class OFMPCSettings(_Settings):
    """Our offset-free MPC (not one of the paper's controllers).

    MPC3's model, weights and horizon (the paper's tuning: the same defaults as
    :class:`MPC3Settings`), augmented with two integrating disturbances estimated by a
    steady-state Kalman filter from the measured position and pneumatic force (the pressures,
    eq. (3)): ``d_v``, a force on the load (friction, model mismatch), and ``d_p``, an offset of
    the delivered pneumatic force (the inner loop). The noise figures below are the filter's
    design covariances (standard deviations per controller sample), not properties of the
    simulated sensors (which are exact). ``target``: ``"trajectory"`` computes the input target
    from the disturbance estimate and the reference's velocity and acceleration preview (model
    inversion); ``"static"`` from the disturbance estimate alone (zero offset at rest only).
    See :mod:`hpea_analysis.control.offset_free`.
    """

    table = "ofmpc"
    uses_pi = True
    #: ``hpea tune`` search space: MPC3's (:attr:`MPC3Settings.tunable`) and the disturbance
    #: random-walk figure of the filter (how fast the estimate follows) [N per sample].
    tunable = {**MPC3Settings.tunable, "sigma_dv": (0.05, 20.0, "log")}
    Ts: float = _p(0.01, "s", "Table 2", "MPC sampling period (MPC3's)")
    N_p: int = _p(15, "samples", "Table 1", "prediction horizon (MPC3's)", POSINT)
    Q: tuple = _p((1e6,), "1/m^2", "Table 1", "output weight (MPC3's)", NONNEG, length=1)
    R1: tuple = _p((0.1, 0.5), "1/N^2", "Table 1",
                   "weight of the input's deviation from its target (MPC3's R1)", NONNEG, length=2)
    R2: tuple = _p((0.1, 0.0), "1/N^2", "Table 1", "input-rate weight diag (MPC3's)", NONNEG, length=2)
    kappa: float = _p(70.0, "1/s", "Table 1", "pneumatic force time constant inverse, eq. (24)")
    C_v_hat_factor: float = _p(*_CV_HAT[1:])
    m_L_hat_factor: float = _p(*_ML_HAT[1:])
    backend: str = _p(*_BACKEND[1:], CHOICE, choices=BACKENDS)
    formulation: str = _p(*_FORMULATION[1:], CHOICE, choices=FORMULATIONS)
    sigma_x: float = _p(1e-5, "m", "choice", "Kalman filter: position measurement noise (std)")
    sigma_F: float = _p(0.5, "N", "choice", "Kalman filter: pneumatic force measurement noise (std)")
    sigma_v: float = _p(1e-3, "m/s", "choice", "Kalman filter: velocity process noise (std per sample)")
    sigma_Fp: float = _p(0.5, "N", "choice", "Kalman filter: pneumatic force process noise (std per sample)")
    #: 3 N per sample: the paper scenario's RMSE 5.40 mm (0.3 N: 6.16, 1 N: 5.64, 10 N: 5.30);
    #: a faster filter gains little and passes more measurement noise.
    sigma_dv: float = _p(3.0, "N", "choice",
                         "Kalman filter: load-force disturbance random walk (std per sample)")
    #: 0.02 N per sample: at 0.5 N the d_p estimate kept a 4 Hz limit cycle (+/-170 um) on a
    #: friction-free plant; at 0.02 N the loop settles (paper scenario 5.40 mm, 0.5 N: 5.35).
    sigma_dp: float = _p(0.02, "N", "choice",
                         "Kalman filter: pneumatic-force offset random walk (std per sample)")
    target: str = _p("trajectory", "-", "choice",
                     "input target: trajectory (disturbance and reference feedforward) or static "
                     "(disturbance only)", CHOICE, choices=("trajectory", "static"))

    def model_args(self, params: Params) -> dict[str, float]:
        """Keyword arguments of :func:`hpea_analysis.model.linear.mpc3_model` (MPC3's model)."""
        return {"Ts": self.Ts, "m_L_hat": self.m_L_hat(params), "C_v_hat": self.C_v_hat(params),
                "kappa": self.kappa}

    def mpc3_settings(self) -> MPC3Settings:
        """The MPC3 settings this controller shares (model, weights, horizon, backend)."""
        return MPC3Settings(**{f.name: getattr(self, f.name) for f in fields(MPC3Settings)})


#: Settings class of each built-in controller (the registry holds the same mapping).
SETTINGS_CLASSES: dict[str, type] = dict(zip(CONTROLLER_NAMES, (MPC1Settings, MPC2Settings,
                                                                MPC3Settings, LinearPDSettings)))


#: Settings class of each controller of our own (registered beside the paper's four, never in
#: :data:`SETTINGS_CLASSES` nor :data:`~hpea_analysis.constants.CONTROLLER_NAMES`: the paper's
#: tables and the report iterate over those).
OWN_SETTINGS_CLASSES: dict[str, type] = {"ofmpc": OFMPCSettings}


def default_settings_for(name: str):
    """The Table 1 settings of a built-in controller."""
    return SETTINGS_CLASSES[name]()


def model_for(name: str, params: Params = TABLE1, settings=None):
    """The prediction model of MPC ``name`` in {'mpc1', 'mpc2', 'mpc3'} with its settings'
    period, model mass and friction (and kappa for MPC3); Table 1 settings by default."""
    from hpea_analysis.model import linear as L

    try:
        build = {"mpc1": L.mpc1_model, "mpc2": L.mpc2_model, "mpc3": L.mpc3_model}[name]
    except KeyError:
        raise ValueError(f"no linear model for controller {name!r}") from None
    s = default_settings_for(name) if settings is None else settings
    return build(params, **s.model_args(params))


def nominal_model_settings(name: str, nominal: Params, plant: Params, settings=None):
    """Settings of ``name`` whose model mass and friction are those of the ``nominal`` plant
    while the controller is built for (and runs on) ``plant`` (model mismatch studies)."""
    s = default_settings_for(name) if settings is None else settings
    return s.replace(m_L_hat_factor=s.m_L_hat(nominal) / plant.m_L,
                     C_v_hat_factor=s.C_v_hat(nominal) / plant.C_v)


def settings_from_mapping(cls: type, data: Mapping[str, Any], base=None, origin: str = ""):
    """Settings of class ``cls`` from a TOML table: every key a field, every value checked;
    errors name the table, the field and the value."""
    base = cls() if base is None else base
    where = f" in {origin}" if origin else ""
    names = {f.name: f for f in fields(cls)}
    changes = {}
    for k, v in data.items():
        if k not in names:
            raise ParameterError(f"[{cls.table}] {k}: unknown setting{where} (settings: {', '.join(names)})")
        f = names[k]
        if "length" in f.metadata:
            if not isinstance(v, (list, tuple)):
                raise ParameterError(f"[{cls.table}] {k} = {v!r}{where}: expected a list of "
                                     f"{f.metadata['length']} numbers")
            v = tuple(float(x) if _is_real(x) else x for x in v)
        elif f.metadata["kind"] != POSINT and _is_real(v):
            v = float(v)
        changes[k] = v
    try:
        return dataclasses.replace(base, **changes)
    except ParameterError as exc:
        raise ParameterError(f"{exc}{where}") from None


def settings_table(settings) -> list[dict[str, Any]]:
    """One record per settings field: name, value, unit, source, description (the same
    records as :func:`hpea_analysis.params.param_table`: the fields carry the same metadata)."""
    return param_table(settings)
