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
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from hpea_analysis.constants import CONTROLLER_NAMES, MPC_NAMES

__all__ = [
    "MOVED",
    "check_field",
    "check_period",
    "param_field",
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
    """HPEA plant parameters (the physics and the inner pressure loop), SI units (Table 1
    unless the source says otherwise).

    The controllers' own settings (weights, horizons, periods, gains, model factors) are not
    here: each controller has its settings class in :mod:`hpea_analysis.control.settings`
    (TOML tables ``[mpc1]``, ``[mpc2]``, ``[mpc3]``, ``[linear]``). The inner PI pressure loop
    (20)-(22) stays here: it is part of the actuator every force controller drives, and the
    plant analyses (the force lag kappa = Psi K_p,p, the loop margins) use it.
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

    def __post_init__(self):
        _validate(self)

    # ---- derived quantities (never stored, always recomputed)
    @property
    def P_mid(self) -> float:
        """Mid pressure (P_s + P_atm)/2 [Pa], Section 3.1."""
        return 0.5 * (self.P_s + self.P_atm)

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
    check_period("Ts_pi", p.Ts_pi, p.dt_plant)
    _check_physics(p)
    limit = STABILITY_LIMIT[p.integrator]
    if p.dt_plant > limit * p.tau_v:
        raise ParameterError(
            f"tau_v = {p.tau_v!r} s: the valve spool lag (8) is unstable under {p.integrator} at "
            f"dt_plant = {p.dt_plant!r} s (needs dt_plant <= {limit:g} tau_v, i.e. tau_v >= "
            f"{p.dt_plant / limit:.4g} s); the plant would diverge")


#: The ratio of specific heats of an ideal gas, K = 1 + 2/f with f >= 3 degrees of freedom:
#: K in (1, 5/3]. At K <= 1 the unchoked branch of (6) degenerates (its exponent (K-1)/K is
#: zero or negative: no flow, or a flow growing as the pressures equalise) and its Jacobian
#: (12) is not finite at the operating point (16); above 5/3 it is no gas.
K_MAX = 5.0 / 3.0
#: Points of |z| in [0, 1] where the orifice area of (7) is checked (non-negative, open at 1).
ORIFICE_CHECK_POINTS = 1001


def _check_physics(p: Params) -> None:
    """The values the equations are defined for, beyond each field's type and sign: the ratio
    of specific heats in (1, :data:`K_MAX`] (eq. (6)) and an orifice area (7) that is never
    negative on |z| in [0, 1] and open at |z| = 1 (a negative area reverses the flow of (6))."""
    if not 1.0 < p.K <= K_MAX:
        raise ParameterError(
            f"K = {p.K!r}: the ratio of specific heats must lie in (1, 5/3] (an ideal gas); at "
            "K <= 1 the unchoked flow of (6) degenerates (exponent (K-1)/K <= 0)")
    worst, at, open_area = math.inf, 0.0, 0.0
    for i in range(ORIFICE_CHECK_POINTS):
        a = i / (ORIFICE_CHECK_POINTS - 1)
        area = ((p.lambda_1 + p.lambda_2 * a + p.lambda_3 * a**2 + p.lambda_4 * a**3
                 + p.lambda_5 * a**4) * (1.0 - math.tanh(p.lambda_6 * a + p.lambda_7)))
        if area < worst:
            worst, at = area, a
        open_area = area
    if not math.isfinite(worst) or worst < 0.0:
        raise ParameterError(
            f"lambda_1..lambda_7: the orifice area (7) is negative ({worst:.3g} fit units) at "
            f"|z| = {at:.3g}; a valve's area must be >= 0 on |z| in [0, 1]")
    if not open_area > 0.0:
        raise ParameterError(
            "lambda_1..lambda_7: the orifice area (7) is zero at |z| = 1 (the valve never opens)")


#: Largest ``dt * |lambda|`` on the negative real axis for which the fixed-step scheme is
#: stable: explicit Euler 2; classical RK4 2.785 (the real root of |1 + z + z^2/2 + z^3/6 +
#: z^4/24| = 1, z = -2.78529). Applied to the valve spool's first-order lag (8), lambda = -1/tau_v.
STABILITY_LIMIT = {"euler": 2.0, "rk4": 2.785}


def check_period(name: str, Ts: float, dt_plant: float, where: str = "") -> None:
    """A sampling period must be a whole multiple of the plant step."""
    ratio = Ts / dt_plant
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ParameterError(
            f"{where}{name} = {Ts!r} s must be a whole multiple of dt_plant = {dt_plant!r} s")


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

#: The field factory and the per-field check, shared with the controller settings classes.
param_field = _p
check_field = _check_field

#: Former flat parameter names, now controller settings: old name -> (tables, new name).
MOVED: dict[str, tuple[tuple[str, ...], str]] = {
    "Ts_linear": (("linear",), "Ts"), "K_Pc": (("linear",), "K_Pc"), "K_Dc": (("linear",), "K_Dc"),
    "K_Pm": (("linear",), "K_Pm"), "K_Dm": (("linear",), "K_Dm"),
    "Ts_mpc": (MPC_NAMES, "Ts"), "N_p": (MPC_NAMES, "N_p"),
    "C_v_hat_factor": (CONTROLLER_NAMES, "C_v_hat_factor"),
    "m_L_hat_factor": (CONTROLLER_NAMES, "m_L_hat_factor"),
    "kappa": (("mpc3",), "kappa"),
    **{f"{w}_mpc{i}": ((f"mpc{i}",), w) for i in (1, 2, 3) for w in ("Q", "R1", "R2")},
    "du_min_mpc2": (("mpc2",), "du_min"), "du_max_mpc2": (("mpc2",), "du_max"),
}


#: Tables of a parameter file that hold controller settings (read by ``load_config``).
CONTROLLER_TABLES = frozenset(t for tables, _ in MOVED.values() for t in tables)


def moved_message(old: str) -> str:
    """``Q_mpc1 moved: write it as Q in table [mpc1]``."""
    tables, new = MOVED[old]
    where = (f"table [{tables[0]}]" if len(tables) == 1
             else "tables " + ", ".join(f"[{t}]" for t in tables))
    return f"{old} moved: write it as {new} in {where}"

#: The paper's parameter set (Table 1 plus the documented choices).
TABLE1 = Params()


#: A table name that reads as a controller's (``[mpc9]``, ``[linear2]``) but is none of
#: :data:`CONTROLLER_TABLES`: named as unknown, not flattened into a "moved" setting.
_CONTROLLER_LIKE = re.compile(r"^((of)?mpc\w*|linear\w*|pd\w*)$", re.IGNORECASE)


def params_from_mapping(data: Mapping[str, Any], base: Params = TABLE1, origin: str = "") -> Params:
    """Override ``base`` with ``data`` (field name -> value), validating every key and value.

    Nested TOML tables are flattened (their keys must still be field names), so a file may
    group fields under ``[plant]``, ``[controller]`` or any other heading.
    """
    where = f" in {origin}" if origin else ""
    flat: dict[str, Any] = {}

    def walk(d, prefix=""):
        for k, v in d.items():
            if not prefix and k in CONTROLLER_TABLES and isinstance(v, Mapping):
                raise ParameterError(f"[{k}]: controller settings{where}; read the file with "
                                     "hpea_analysis.control.config.load_config")
            top = prefix.split(".")[0]
            if prefix and k in MOVED and not isinstance(v, Mapping) and _CONTROLLER_LIKE.match(top):
                tables = ", ".join(f"[{t}]" for t in sorted(CONTROLLER_TABLES))
                raise ParameterError(f"[{top}]: unknown table{where} ({prefix}{k} is a controller "
                                     f"setting; the controller tables are {tables})")
            if isinstance(v, Mapping):
                walk(v, prefix + k + ".")
            else:
                if k in flat:
                    raise ParameterError(f"{prefix}{k}: given twice{where}")
                flat[k] = (prefix + k, v)

    walk(data)
    changes = {}
    for k, (path, v) in flat.items():
        if k in MOVED:
            raise ParameterError(f"{moved_message(k)}{where}")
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
    """Read a UTF-8 TOML file (a byte-order mark is accepted); any failure raises ``error``
    with a one-line message naming it."""
    path = Path(path)
    try:
        if path.is_file() and path.stat().st_size > MAX_TOML_BYTES:
            raise error(f"{path}: {path.stat().st_size:,} bytes, more than the "
                        f"{MAX_TOML_BYTES:,} a {what} may have (hpea_analysis.params.MAX_TOML_BYTES)")
        text = path.read_text(encoding="utf-8-sig")  # a UTF-8 byte-order mark is accepted
    except OSError as exc:
        raise error(f"cannot read {what} {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a UTF-8 text file") from None
    depth = _nesting_depth(text)
    if depth > MAX_TOML_DEPTH:
        raise error(f"{path}: arrays or inline tables nested {depth} deep, more than the "
                    f"{MAX_TOML_DEPTH} a {what} may have (hpea_analysis.params.MAX_TOML_DEPTH)")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None
    except (RecursionError, MemoryError):
        raise error(f"{path}: too deeply nested or too large to read as a {what}") from None


#: Largest input TOML file [bytes] (the shipped ones are below 100 kB).
MAX_TOML_BYTES = 16 * 1024 * 1024
#: Deepest nesting of arrays and inline tables in an input TOML file (the shipped ones: 2).
MAX_TOML_DEPTH = 32


def _nesting_depth(text: str) -> int:
    """The deepest nesting of ``[``/``{`` inside values (outside strings and comments), a
    bound taken before the recursive parser sees the text; a table header ``[a]`` or ``[[a]]``
    at a line's start counts as at most 2."""
    depth = best = 0
    quote = ""
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 2
                continue
            if c == quote:
                quote = ""
        elif c in "\"'":
            quote = c
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        elif c in "[{":
            depth += 1
            best = max(best, depth)
        elif c in "]}":
            depth = max(0, depth - 1)
        i += 1
    return best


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
