"""Table 1 of Rouzbeh & Bone (2020) as one immutable, typed parameter set in SI units.

Every field carries its unit, its source (``Table 1``, ``derived`` or ``choice``) and a
one-line description in its dataclass metadata. ``load_params`` reads a TOML file of
overrides and validates every field before anything is simulated.

Only this module reads parameter files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

__all__ = [
    "HPEAInputError",
    "ParameterError",
    "Params",
    "TABLE1",
    "load_params",
    "params_from_mapping",
    "param_table",
    "params_hash",
]


class HPEAInputError(ValueError):
    """Base class of every user-input error (parameters, scenarios, references).

    The CLI turns it into a one-line message and exit status 2.
    """


class ParameterError(HPEAInputError):
    """A parameter value or file is invalid; the message names the field and the value."""


# Validation kinds: what a field must satisfy.
POS = "positive"  # finite and > 0
NONNEG = "nonnegative"  # finite and >= 0
FINITE = "finite"  # any finite real
FRACTION = "open-unit"  # in (0, 1)
POSINT = "positive-int"
CHOICE = "choice"


def _p(value, unit, source, doc, kind=POS, choices=None, length=None):
    """Field factory: default value with unit/source/doc metadata."""
    meta = {"unit": unit, "source": source, "doc": doc, "kind": kind}
    if choices is not None:
        meta["choices"] = tuple(choices)
    if length is not None:
        meta["length"] = length
    return field(default=value, metadata=meta)


@dataclass(frozen=True)
class Params:
    """HPEA plant and controller parameters, SI units (Table 1 unless the source says otherwise).

    Vectors (weights, bounds) are tuples; a diagonal weight matrix is given by its diagonal.
    """

    # --- payload and friction, eqs. (1)-(2)
    m_L: float = _p(10.0, "kg", "Table 1", "load mass")
    C_v: float = _p(44.4, "N s/m", "Table 1", "viscous friction coefficient", NONNEG)
    F_kf: float = _p(13.0, "N", "Table 1", "kinetic (Coulomb) friction force", NONNEG)
    F_sf: float = _p(18.0, "N", "Table 1", "static (break-away) friction force", NONNEG)
    # --- cylinder, eqs. (3)-(5)
    A_A: float = _p(4.909e-4, "m^2", "Table 1", "effective piston area, chamber A")
    A_B: float = _p(4.123e-4, "m^2", "Table 1", "effective piston area, chamber B (rod side)")
    L_S: float = _p(0.3, "m", "Table 1", "cylinder stroke")
    L_DV: float = _p(0.03, "m", "Table 1", "equivalent dead-volume length of each chamber")
    P_atm: float = _p(101000.0, "Pa", "Table 1", "atmospheric pressure (absolute)")
    P_s: float = _p(404000.0, "Pa", "Table 1", "supply pressure (absolute)")
    R: float = _p(287.0, "J/(kg K)", "Table 1", "specific gas constant of air")
    T: float = _p(293.0, "K", "Table 1", "air temperature")
    # --- valves, eqs. (6)-(8)
    K: float = _p(1.4, "1", "Table 1", "ratio of specific heats of air")
    C_1: float = _p(0.040418, "sqrt(K)/(m/s)", "Table 1",
                    "choked-flow constant sqrt(K/R (2/(K+1))^((K+1)/(K-1)))")
    C_2: float = _p(0.156174, "sqrt(K)/(m/s)", "Table 1",
                    "unchoked-flow constant sqrt(2K/(R(K-1)))")
    C_f: float = _p(0.5393, "1", "Table 1", "valve discharge coefficient")
    P_cr: float = _p(0.528, "1", "Table 1", "critical pressure ratio", FRACTION)
    lambda_1: float = _p(0.585, "fit unit", "Table 1", "orifice-area fit (7), constant", FINITE)
    lambda_2: float = _p(-7.51, "fit unit", "Table 1", "orifice-area fit (7), |z| coefficient", FINITE)
    lambda_3: float = _p(38.1, "fit unit", "Table 1", "orifice-area fit (7), |z|^2 coefficient", FINITE)
    lambda_4: float = _p(-46.9, "fit unit", "Table 1", "orifice-area fit (7), |z|^3 coefficient", FINITE)
    lambda_5: float = _p(18.2, "fit unit", "Table 1", "orifice-area fit (7), |z|^4 coefficient", FINITE)
    lambda_6: float = _p(-21.3, "1", "Table 1", "orifice-area fit (7), tanh slope", FINITE)
    lambda_7: float = _p(3.42, "1", "Table 1", "orifice-area fit (7), tanh offset", FINITE)
    lambda_8: float = _p(5e-5, "m^2", "Table 1", "linear orifice model A_v = lambda_8 z + lambda_9 (MPC1), slope")
    lambda_9: float = _p(0.0, "m^2", "Table 1", "linear orifice model (MPC1), offset", FINITE)
    orifice_fit_unit: float = _p(
        1e-6, "m^2 per fit unit", "choice",
        "area unit of the fit (7): 1e-6 means (7) gives mm^2 (see Modelling choices)")
    tau_v: float = _p(0.0015, "s", "Table 1", "valve spool time constant, eq. (8)")
    # --- plant integration
    dt_plant: float = _p(0.0005, "s", "Table 1", "numerical integration time step of the plant")
    integrator: str = _p("rk4", "-", "choice", "fixed-step scheme for the plant", CHOICE,
                         choices=("rk4", "euler"))
    v_stick: float = _p(1e-4, "m/s", "choice",
                        "Karnopp band: |v| below this with |F| < F_sf counts as stuck")
    F_e_max: float = _p(30.0, "N", "Section 4", "electric actuator force limit |F_e| <= F_e_max")
    # --- inner pressure loop, eqs. (20)-(22)
    K_pp: float = _p(5e-5, "1/Pa", "Table 1", "pressure PI proportional gain, eq. (21)")
    K_Ip: float = _p(5e-4, "1/(Pa s)", "Table 1", "pressure PI integral gain, eq. (21)")
    Gamma: float = _p(5000.0, "Pa s", "Table 1", "integral bound of the PI law (21)")
    gamma_mode: str = _p(
        "error_integral", "-", "choice",
        "where Gamma bounds the integral: 'error_integral' (Table 1 unit Pa s: bound on the "
        "trapezoidal error integral, term <= K_Ip*Gamma) or 'as_printed' (bound on phi of (21))",
        CHOICE, choices=("error_integral", "as_printed"))
    Ts_pi: float = _p(0.001, "s", "choice", "sampling period of the inner PI loop with MPC2/MPC3")
    # --- linear two-loop controller, eqs. (26)-(27)
    Ts_linear: float = _p(0.001, "s", "Table 2", "sampling period of the linear controller")
    K_Pc: float = _p(2000.0, "N/m", "Table 1", "pneumatic PD proportional gain, eq. (26)", NONNEG)
    K_Dc: float = _p(30.0, "N s/m", "Table 1", "pneumatic PD derivative gain, eq. (26)", NONNEG)
    K_Pm: float = _p(500.0, "N/m", "Table 1", "motor PD proportional gain, eq. (27)", NONNEG)
    K_Dm: float = _p(50.0, "N s/m", "Table 1", "motor PD derivative gain, eq. (27)", NONNEG)
    # --- MPC, eqs. (17)-(19), (23)-(25)
    Ts_mpc: float = _p(0.01, "s", "Table 2", "MPC sampling period")
    N_p: int = _p(15, "samples", "Table 1", "prediction horizon", POSINT)
    C_v_hat_factor: float = _p(0.8, "1", "Section 4", "model friction C_v_hat = factor * C_v")
    m_L_hat_factor: float = _p(1.0, "1", "choice", "model mass m_L_hat = factor * m_L (paper: exact)")
    kappa: float = _p(70.0, "1/s", "Table 1", "pneumatic force time constant inverse, eq. (24)")
    Q_mpc1: tuple = _p((1e4, 1e-3), "[1/m^2, 1/Pa^2]", "Table 1", "MPC1 output weight diag",
                       NONNEG, length=2)
    R1_mpc1: tuple = _p((1.0, 1.0, 1.0, 1.0, 1e-3), "[1,1,1,1,1/N^2]", "Table 1",
                        "MPC1 input weight diag", NONNEG, length=5)
    R2_mpc1: tuple = _p((0.0, 0.0, 0.0, 0.0, 0.0), "[1,1,1,1,1/N^2]", "Table 1",
                        "MPC1 input-rate weight diag (Table 1: 0)", NONNEG, length=5)
    Q_mpc2: tuple = _p((1e6,), "1/m^2", "Table 1", "MPC2 output weight", NONNEG, length=1)
    R1_mpc2: tuple = _p((0.1, 0.5), "1/N^2", "Table 1", "MPC2 input weight diag", NONNEG, length=2)
    R2_mpc2: tuple = _p((0.1, 0.0), "1/N^2", "Table 1", "MPC2 input-rate weight diag", NONNEG, length=2)
    Q_mpc3: tuple = _p((1e6,), "1/m^2", "Table 1", "MPC3 output weight", NONNEG, length=1)
    R1_mpc3: tuple = _p((0.1, 0.5), "1/N^2", "Table 1", "MPC3 input weight diag", NONNEG, length=2)
    R2_mpc3: tuple = _p((0.1, 0.0), "1/N^2", "Table 1", "MPC3 input-rate weight diag", NONNEG, length=2)
    du_min_mpc2: tuple = _p((-30.0, -60.0), "N", "Table 1", "MPC2 rate bound, lower (19)", FINITE, length=2)
    du_max_mpc2: tuple = _p((30.0, 60.0), "N", "Table 1", "MPC2 rate bound, upper (19)", FINITE, length=2)

    def __post_init__(self):
        _validate(self)

    # ---- derived quantities (never stored, always recomputed)
    @property
    def P_mid(self) -> float:
        """Mid pressure (P_s + P_atm)/2 [Pa], Section 3.1."""
        return 0.5 * (self.P_s + self.P_atm)

    @property
    def C_v_hat(self) -> float:
        """Model viscous friction C_v_hat = 0.8 C_v [N s/m], Section 4."""
        return self.C_v_hat_factor * self.C_v

    @property
    def m_L_hat(self) -> float:
        """Model mass [kg]."""
        return self.m_L_hat_factor * self.m_L

    @property
    def F_p_max(self) -> float:
        """Largest pneumatic force the pressures allow: P_A = P_s, P_B = P_atm [N]."""
        return (self.P_s - self.P_atm) * self.A_A

    @property
    def F_p_min(self) -> float:
        """Most negative pneumatic force: P_A = P_atm, P_B = P_s [N]."""
        return -(self.P_s - self.P_atm) * self.A_B

    def replace(self, **changes) -> "Params":
        """Copy with fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in fields(self)}


def _validate(p: Params) -> None:
    for f in fields(p):
        _check_field(f, getattr(p, f.name))
    if p.P_s <= p.P_atm:
        raise ParameterError(f"P_s = {p.P_s!r} Pa must exceed P_atm = {p.P_atm!r} Pa")
    if p.F_kf > p.F_sf:
        raise ParameterError(
            f"F_kf = {p.F_kf!r} N must not exceed F_sf = {p.F_sf!r} N (kinetic <= static friction)")
    for a, b in zip(p.du_min_mpc2, p.du_max_mpc2):
        if not a < 0 < b:
            raise ParameterError(
                f"du_min_mpc2 = {list(p.du_min_mpc2)!r} and du_max_mpc2 = {list(p.du_max_mpc2)!r}"
                " must satisfy du_min < 0 < du_max element-wise")
    for name in ("Ts_mpc", "Ts_pi", "Ts_linear"):
        ratio = getattr(p, name) / p.dt_plant
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ParameterError(
                f"{name} = {getattr(p, name)!r} s must be a whole multiple of dt_plant = {p.dt_plant!r} s")


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_scalar(name, v, kind, unit):
    if not _is_real(v):
        raise ParameterError(f"{name} = {v!r}: expected a number [{unit}], got {type(v).__name__}")
    if not math.isfinite(v):
        raise ParameterError(f"{name} = {v!r}: must be finite [{unit}]")
    if kind == POS and not v > 0:
        raise ParameterError(f"{name} = {v!r}: must be > 0 [{unit}]")
    if kind == NONNEG and not v >= 0:
        raise ParameterError(f"{name} = {v!r}: must be >= 0 [{unit}]")
    if kind == FRACTION and not 0 < v < 1:
        raise ParameterError(f"{name} = {v!r}: must lie in (0, 1)")


def _check_field(f, v):
    m = f.metadata
    kind, unit, name = m["kind"], m["unit"], f.name
    if kind == CHOICE:
        if v not in m["choices"]:
            raise ParameterError(f"{name} = {v!r}: must be one of {list(m['choices'])}")
        return
    if kind == POSINT:
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ParameterError(f"{name} = {v!r}: must be a positive integer")
        return
    if "length" in m:
        if not isinstance(v, tuple) or len(v) != m["length"]:
            raise ParameterError(f"{name} = {v!r}: expected a list of {m['length']} numbers [{unit}]")
        for x in v:
            _check_scalar(name, x, kind, unit)
        return
    _check_scalar(name, v, kind, unit)


_FIELDS = {f.name: f for f in fields(Params)}

#: The paper's parameter set (Table 1 plus the documented choices).
TABLE1 = Params()


def params_from_mapping(data: Mapping[str, Any], base: Params = TABLE1, origin: str = "") -> Params:
    """Override ``base`` with ``data`` (field name -> value), validating every key and value.

    Nested TOML tables are flattened (their keys must still be field names), so a file may
    group fields under ``[plant]``, ``[controller]`` or any other heading.
    """
    where = f" in {origin}" if origin else ""
    flat: dict[str, Any] = {}

    def walk(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, Mapping):
                walk(v, prefix + k + ".")
            else:
                if k in flat:
                    raise ParameterError(f"{prefix}{k}: given twice{where}")
                flat[k] = (prefix + k, v)

    walk(data)
    changes = {}
    for k, (path, v) in flat.items():
        if k not in _FIELDS:
            close = [n for n in _FIELDS if n.lower() == k.lower()]
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ParameterError(f"{path}: unknown parameter{where}{hint}")
        f = _FIELDS[k]
        if "length" in f.metadata:
            if not isinstance(v, (list, tuple)):
                raise ParameterError(
                    f"{k} = {v!r}{where}: expected a list of {f.metadata['length']} numbers")
            v = tuple(float(x) if _is_real(x) else x for x in v)
        elif f.metadata["kind"] not in (CHOICE, POSINT) and _is_real(v):
            v = float(v)
        changes[k] = v
    try:
        return dataclasses.replace(base, **changes)
    except ParameterError as exc:
        raise ParameterError(f"{exc}{where}") from None


def load_params(path: str | Path | None = None, base: Params = TABLE1) -> Params:
    """Load a TOML file of parameter overrides on top of ``base`` (Table 1).

    Raises
    ------
    ParameterError
        Unreadable file, bad TOML, unknown key, wrong type, or a value out of range.
    """
    if path is None:
        return base
    data = read_toml(path, ParameterError, "parameter file")
    return params_from_mapping(data, base, origin=str(path))


def read_toml(path: str | Path, error: type[HPEAInputError], what: str) -> dict:
    """Read a UTF-8 TOML file; any failure raises ``error`` with a one-line message naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"cannot read {what} {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a UTF-8 text file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None


def param_table(p: Params = TABLE1) -> list[dict[str, Any]]:
    """One record per field: name, value, unit, source, description."""
    rows = []
    for f in fields(p):
        v = getattr(p, f.name)
        rows.append({"name": f.name, "value": list(v) if isinstance(v, tuple) else v,
                     "unit": f.metadata["unit"], "source": f.metadata["source"],
                     "description": f.metadata["doc"]})
    return rows


def params_hash(p: Params) -> str:
    """SHA-256 of the canonical JSON form of the parameter set."""
    blob = json.dumps(p.to_dict(), sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()
