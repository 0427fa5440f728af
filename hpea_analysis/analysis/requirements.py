"""Closed-loop requirements as signal temporal logic (STL), and their robustness on a run.

A requirement is data (``requirements/*.toml``, :func:`load_requirements`): an STL formula over
the signals of one run (:data:`SIGNALS`, per plant step, SI units), its kind (safety,
performance, smoothness), its source (a section of the paper, or "ours") and the unit of its
robustness. :func:`robustness` monitors each formula offline with rtamt's discrete-time
monitor on the run's own samples and returns the robustness at t = 0: positive, satisfied with
that margin; negative, violated by that much.

Besides the recorded signals the formulas see a few derived from the reference itself (how long
the reference has been held since its last step, the size of that step, each sine's age,
amplitude and frequency, the valves' total variation per second), so that a requirement such
as "after a step of at most A, |e| <= E from T on until the next change" is an ``always`` over
one run, without the scenario file. Conditions are written ``GATE * (margin) >= 0``: a guard's
robustness is then far larger than any consequent's (:data:`GATE`), so a requirement's
robustness is its consequent's margin, in its unit; a requirement whose guard never holds is
vacuous and reported as ``+inf``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from hpea_analysis.params import HPEAInputError, Params, read_toml
from hpea_analysis.sim.scenarios import JUMP_SPEED_M_S

__all__ = ["RequirementError", "Requirement", "RequirementSet", "SIGNALS", "CONSTANTS", "KINDS",
           "GATE", "VACUOUS", "TV_WINDOW_S", "load_requirements", "requirements_from_mapping",
           "default_requirements", "DEFAULT_REQUIREMENTS", "signals_of", "robustness",
           "robustness_of_signals", "robustness_row", "ROW_PREFIX"]

KINDS = ("safety", "performance", "smoothness")

#: Multiplier of a guard's margin [1/unit]: 1e12 times one plant step (0.5 ms) is 5e8, above any
#: consequent margin in SI (pressures at most ~4e5 Pa), so a guard never sets the robustness.
GATE = 1e12
#: A robustness at or above this comes from a guard that never held (vacuous): reported as +inf.
VACUOUS = 1e8
#: Trailing window of the valves' total variation per second [s].
TV_WINDOW_S = 1.0

#: Signals a formula may use: name -> (unit, description). Per plant step, SI.
SIGNALS: dict[str, tuple[str, str]] = {
    "t": ("s", "time"),
    "x_d": ("m", "reference position"),
    "v_d": ("m/s", "reference velocity"),
    "x_p": ("m", "load position"),
    "e": ("m", "tracking error x_d - x_p"),
    "v": ("m/s", "load velocity"),
    "P_A": ("Pa", "chamber A pressure (absolute)"),
    "P_B": ("Pa", "chamber B pressure (absolute)"),
    "F_p": ("N", "pneumatic force from the pressures, eq. (3)"),
    "F_e": ("N", "applied electric force"),
    "u_v1": ("1", "applied command of valve 1 (supply -> A)"),
    "u_v2": ("1", "applied command of valve 2 (A -> atmosphere)"),
    "u_v3": ("1", "applied command of valve 3 (supply -> B)"),
    "u_v4": ("1", "applied command of valve 4 (B -> atmosphere)"),
    "stop_gap": ("m", "distance to the nearer end stop, L_S/2 - |x_p|"),
    "step_hold_s": ("s", "time since the last step of x_d while x_d has not changed since; -1 otherwise"),
    "last_step_m": ("m", "size |jump| of the last step of x_d (0 before any)"),
    "to_change_s": ("s", "time until the next change of the reference (inf when none follows)"),
    "to_jump_s": ("s", "time until the next step (jump) of x_d (inf when none follows)"),
    "sine_s": ("s", "time since the current sine segment started; -1 outside a sine"),
    "sine_amp_m": ("m", "amplitude of the current sine (0 outside)"),
    "sine_hz": ("Hz", "frequency of the current sine (0 outside)"),
    "tv_uv": ("1/s", f"total variation of u_v1..u_v4 over the trailing {TV_WINDOW_S:g} s, per second"),
}

#: Constants a formula may use: name -> (unit, description); Params fields are the run's plant.
CONSTANTS: dict[str, tuple[str, str]] = {
    "F_e_max": ("N", "largest electric force (Table 1)"),
    "P_atm": ("Pa", "atmospheric pressure (Table 1)"),
    "P_s": ("Pa", "supply pressure (Table 1)"),
    "L_S": ("m", "cylinder stroke (Table 1)"),
    "GATE": ("1/unit", "multiplier of a guard's margin (module docstring)"),
}

# Words of rtamt's STL grammar that are not signal names.
_KEYWORDS = {"always", "eventually", "historically", "once", "since", "until", "and", "or", "not",
             "implies", "iff", "xor", "abs", "sqrt", "exp", "pow", "rise", "fall", "prev", "next",
             "true", "false", "G", "F", "H", "O", "U", "S", "X", "s", "ms", "us", "ns"}
_IDENT = re.compile(r"(?<![\w.])([A-Za-z_][A-Za-z0-9_]*)")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_KEYS = {"name", "kind", "source", "unit", "formula", "description"}
_REQUIRED = ("name", "kind", "source", "unit", "formula")


class RequirementError(HPEAInputError):
    """A requirement file or requirement is invalid (one line naming the file and requirement)."""


@dataclass(frozen=True)
class Requirement:
    """One closed-loop requirement: an STL formula over :data:`SIGNALS` and :data:`CONSTANTS`."""

    name: str
    kind: str
    source: str
    unit: str
    formula: str
    description: str = ""

    def to_dict(self) -> dict[str, str]:
        return {"name": self.name, "kind": self.kind, "source": self.source, "unit": self.unit,
                "formula": self.formula, "description": self.description}


@dataclass(frozen=True)
class RequirementSet:
    """The requirements of one file, in file order."""

    name: str
    requirements: tuple
    source: str = ""
    description: str = ""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.requirements)

    def __getitem__(self, name: str) -> Requirement:
        for r in self.requirements:
            if r.name == name:
                return r
        raise KeyError(name)

    def subset(self, names: Sequence[str]) -> "RequirementSet":
        return RequirementSet(self.name, tuple(self[n] for n in names), self.source, self.description)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description,
                "requirement": [r.to_dict() for r in self.requirements]}


def _declare(spec, constants: Mapping[str, float]) -> None:
    for s in SIGNALS:
        spec.declare_var(s, "float")
    for c, v in constants.items():
        spec.declare_const(c, "float", repr(float(v)))


def _rtamt():
    """rtamt, imported with its parser runtime's DeprecationWarning silenced (antlr4 4.7, which
    rtamt pins, imports typing.io; Python 3.12 removes it)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import rtamt
    return rtamt


def _spec(formula: str, constants: Mapping[str, float], dt: float):
    rtamt = _rtamt()

    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    spec.set_sampling_period(int(round(dt * 1e9)), "ns", 0.1)
    _declare(spec, constants)
    spec.spec = formula
    spec.parse()
    return spec


def _constants(params: Params) -> dict[str, float]:
    return {"F_e_max": params.F_e_max, "P_atm": params.P_atm, "P_s": params.P_s, "L_S": params.L_S,
            "GATE": GATE}


def _check_formula(formula: str, where: str) -> None:
    """Unknown names and syntax, checked by parsing with rtamt (Table 1's constants)."""
    from hpea_analysis.params import TABLE1

    RTAMTException = _rtamt().RTAMTException

    unknown = sorted({m for m in _IDENT.findall(formula)
                      if m not in SIGNALS and m not in CONSTANTS and m not in _KEYWORDS})
    if unknown:
        raise RequirementError(f"{where}: unknown signal {unknown[0]!r} in formula (signals: "
                               f"{', '.join(SIGNALS)}; constants: {', '.join(CONSTANTS)})")
    try:
        _spec(formula, _constants(TABLE1), TABLE1.dt_plant)
    except KeyError as exc:  # rtamt names an undeclared identifier so
        raise RequirementError(f"{where}: unknown signal {exc.args[0]!r} in formula") from None
    except (RTAMTException, Exception) as exc:  # rtamt's parser raises several types
        text = " ".join(str(exc).split())
        raise RequirementError(f"{where}: not a valid STL formula: {text}") from None


def requirements_from_mapping(data: Mapping[str, Any], origin: str = "requirements") -> RequirementSet:
    """A validated :class:`RequirementSet` from a TOML document (errors name ``origin``)."""
    top = {"name", "description", "requirement"}
    for k in data:
        if k not in top:
            raise RequirementError(f"{origin}: unknown key {k!r} (keys: {', '.join(sorted(top))})")
    reqs = data.get("requirement")
    if not isinstance(reqs, list) or not reqs:
        raise RequirementError(f"{origin}: no [[requirement]] tables")
    out, seen = [], set()
    for i, r in enumerate(reqs, 1):
        label = r.get("name", f"#{i}") if isinstance(r, Mapping) else f"#{i}"
        where = f"{origin}: requirement {label!r}"
        if not isinstance(r, Mapping):
            raise RequirementError(f"{where}: expected a table [[requirement]]")
        for k in r:
            if k not in _KEYS:
                raise RequirementError(f"{where}: unknown field {k!r} (fields: {', '.join(sorted(_KEYS))})")
        for k in _REQUIRED:
            if k not in r:
                raise RequirementError(f"{where}: missing field {k!r}")
            if not isinstance(r[k], str) or not r[k].strip():
                raise RequirementError(f"{where}: {k} = {r[k]!r}: expected a non-empty string")
        if not _NAME.match(r["name"]):
            raise RequirementError(f"{where}: name must be lower case letters, digits and _")
        if r["name"] in seen:
            raise RequirementError(f"{where}: a second requirement of that name")
        seen.add(r["name"])
        if r["kind"] not in KINDS:
            raise RequirementError(f"{where}: kind = {r['kind']!r}: expected one of {list(KINDS)}")
        _check_formula(r["formula"], where)
        out.append(Requirement(r["name"], r["kind"], r["source"], r["unit"], r["formula"],
                               str(r.get("description", ""))))
    name = data.get("name", Path(origin).stem)
    if not isinstance(name, str):
        raise RequirementError(f"{origin}: name = {name!r}: expected a string")
    return RequirementSet(name, tuple(out), origin, str(data.get("description", "")))


def load_requirements(path: str | Path) -> RequirementSet:
    """Read and validate a requirement file (:class:`RequirementError` on any bad field)."""
    path = Path(path)
    return requirements_from_mapping(read_toml(path, RequirementError, "requirement file"), str(path))


#: The shipped requirement set (a copy of the repository's ``requirements/hpea.toml``).
DEFAULT_REQUIREMENTS = Path(__file__).resolve().parents[1] / "data" / "requirements.toml"


def default_requirements() -> RequirementSet:
    """The shipped requirement set (:data:`DEFAULT_REQUIREMENTS`)."""
    return load_requirements(DEFAULT_REQUIREMENTS)


def _last_index(mask: np.ndarray) -> np.ndarray:
    """For each k, the largest i <= k with mask[i] (-1 when none)."""
    idx = np.where(mask, np.arange(len(mask)), -1)
    return np.maximum.accumulate(idx) if len(idx) else idx


def signals_of(result) -> dict[str, np.ndarray]:
    """Every signal of :data:`SIGNALS` of a :class:`~hpea_analysis.sim.result.ClosedLoopResult`
    (per plant step, float arrays of length ``n_steps``)."""
    dt = float(result.dt_plant)
    x_d, v_d, a_d = (np.asarray(a, dtype=float) for a in (result.x_d, result.v_d, result.a_d))
    n = len(x_d)
    k = np.arange(n)
    sig = {"t": np.asarray(result.t, float), "x_d": x_d, "v_d": v_d,
           "x_p": np.asarray(result.x_p, float), "v": np.asarray(result.v, float),
           "P_A": np.asarray(result.P_A, float), "P_B": np.asarray(result.P_B, float),
           "F_p": np.asarray(result.F_p, float), "F_e": np.asarray(result.F_e, float)}
    sig["e"] = x_d - sig["x_p"]
    u = np.asarray(result.u_v, float)
    for i in range(4):
        sig[f"u_v{i + 1}"] = u[:, i]
    sig["stop_gap"] = 0.5 * result.params.L_S - np.abs(sig["x_p"])
    # steps: a jump faster than JUMP_SPEED_M_S (the rule that reads CSV references as steps)
    dx = np.diff(x_d, prepend=x_d[:1])
    jump = np.abs(dx) > JUMP_SPEED_M_S * dt
    change = (dx != 0.0) | (v_d != 0.0)  # any change of the reference, the jumps included
    lj, lc = _last_index(jump), _last_index(change)
    held = (lj >= 0) & (lc == lj)  # the last change was a step: held since
    sig["step_hold_s"] = np.where(held, (k - lj) * dt, -1.0)
    sig["last_step_m"] = np.where(lj >= 0, np.abs(dx[np.maximum(lj, 0)]), 0.0)
    nxt = np.where(change, k, n)  # the next change after k (offline: the whole run is known)
    nc = np.minimum.accumulate(nxt[::-1])[::-1] if n else nxt
    nc = np.concatenate([nc[1:], [n]]) if n else nc
    sig["to_change_s"] = np.where(nc < n, (nc - k) * dt, math.inf)
    nj = np.where(jump, k, n)
    nj = np.minimum.accumulate(nj[::-1])[::-1] if n else nj
    nj = np.concatenate([nj[1:], [n]]) if n else nj
    sig["to_jump_s"] = np.where(nj < n, (nj - k) * dt, math.inf)
    # sines: each segment whose reference moves with a velocity; f = max|a| / (2 pi max|v|)
    sine_s, amp, hz = np.full(n, -1.0), np.zeros(n), np.zeros(n)
    seg = np.asarray(result.segment)
    starts = np.flatnonzero(np.diff(seg, prepend=seg[:1] - 1) != 0) if n else np.array([], int)
    for a, b in zip(starts, list(starts[1:]) + [n]):
        vmax, amax = float(np.max(np.abs(v_d[a:b]))), float(np.max(np.abs(a_d[a:b])))
        if vmax > 0 and amax > 0:
            sine_s[a:b] = (k[a:b] - a) * dt
            hz[a:b] = amax / (2 * math.pi * vmax)
            amp[a:b] = vmax * vmax / amax
    sig["sine_s"], sig["sine_amp_m"], sig["sine_hz"] = sine_s, amp, hz
    du = np.sum(np.abs(np.diff(u, axis=0, prepend=u[:1])), axis=1)
    cs = np.cumsum(du)
    w = max(1, int(round(TV_WINDOW_S / dt)))
    before = np.concatenate([np.zeros(w), cs[:-w]]) if n > w else np.zeros(n)
    sig["tv_uv"] = (cs - before) / TV_WINDOW_S
    return sig


def robustness_of_signals(signals: Mapping[str, np.ndarray], dt: float, params: Params,
                          requirements: RequirementSet) -> dict[str, float]:
    """Robustness at t = 0 of each requirement on the sampled ``signals`` (rtamt, offline,
    discrete time with period ``dt``); ``+inf`` for a vacuous one (:data:`VACUOUS`)."""
    n = len(signals["t"])
    data = {"time": (np.arange(n) * dt).tolist()}
    data.update({s: np.asarray(signals[s], float).tolist() for s in SIGNALS})
    out = {}
    for r in requirements.requirements:
        spec = _spec(r.formula, _constants(params), dt)
        rob = float(spec.evaluate(data)[0][1])
        out[r.name] = math.inf if rob >= VACUOUS else rob
    return out


def robustness(result, requirements: RequirementSet | None = None) -> dict[str, float]:
    """Robustness of each requirement on a run (:class:`~hpea_analysis.sim.result.ClosedLoopResult`):
    ``{name: value}`` in each requirement's unit; default the shipped set. A run with no
    samples gives NaN."""
    requirements = default_requirements() if requirements is None else requirements
    if result.n_steps == 0:
        return {r.name: math.nan for r in requirements.requirements}
    return robustness_of_signals(signals_of(result), float(result.dt_plant), result.params, requirements)


#: Prefix of the robustness fields of a study row or a Table 2 record.
ROW_PREFIX = "rob_"


def robustness_row(result, requirements: RequirementSet | None = None) -> dict[str, float]:
    """``{"rob_<name>": value}`` for a study row or Table 2 record (one call: ``row.update(...)``)."""
    return {ROW_PREFIX + k: v for k, v in robustness(result, requirements).items()}
