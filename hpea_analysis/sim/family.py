"""Parameterized families of paper-shaped reference trajectories ("The physical limit").

Section 4 of the paper says only that its reference is "made up of step inputs, a 1 Hz sine
wave, then a faster 4 Hz sine wave" and that it "led to multiple saturations of the valve
commands and electric actuator force". This module turns that sentence into a family of
:class:`~hpea_analysis.sim.scenarios.Scenario` objects with eight real parameters ``theta``;
:mod:`hpea_analysis.analysis.identify` searches it for the members whose linear-controller run
reproduces the paper's Table 2 figures.

Two families are defined. The *wide* family (:data:`FAMILY_PARAMETERS`, :func:`default_family`)
is the one the shipped identification uses; the first, eight-parameter family
(:data:`V1_PARAMETERS`, :func:`v1_family`) is kept for the first identification
(``scenarios/paper_identified_v1.toml``, ``studies/paper_matching_set_v1.toml``), which a
lower bound on the RMSE any controller can reach showed to be physically inadmissible.
:func:`family_scenario` tells the two apart by the parameter names it is given.

The wide family widens the v1 shape as far as Section 4's words allow: 1-4 steps at free
levels, each sine's amplitude, length and level (the position it oscillates about), the rests::

    hold   rest_s                        rest at x_d = 0
    step   to step1_m, step_hold_s       first step
    ...    (n_steps steps in all, 1-4; step2_m..step4_m beyond n_steps are unused)
    step   to level 1, pause_s           the 1 Hz sine's level
    sine   sine1_amp_m, 1 Hz, sine1_s    the 1 Hz sine about level 1
    step   to level 4, pause_s           the 4 Hz sine's level
    sine   sine4_amp_m, 4 Hz, sine4_s    the faster 4 Hz sine about level 4
    step   to 0, rest_s                  final rest

with level = ``sine*_level_rel * (L_S/2 - 20 mm - sine*_amp_m)``: the level is a fraction in
[-1, 1] of the room the amplitude leaves, so the box bounds alone keep every member inside
``|x_d| <= L_S/2 - 20 mm``. ``n_steps`` is a real parameter in [0.5, 4.5] rounded to the
nearest integer (so a box search can vary it).

The v1 shape (every member, in this order)::

    hold   rest_s                      rest at x_d = 0
    step   to step1_m,  step_hold_s    first step (its sign and size give the order)
    step   to step2_m,  step_hold_s    second step
    step   to 0,        step_hold_s    back to the centre
    sine   sine1_amp_m, 1 Hz, sine1_s  the 1 Hz sine about 0
    step   to 0,        rest_s         rest at the centre (a hold if sine1_s is whole cycles)
    sine   sine4_amp_m, 4 Hz, sine4_s  the faster 4 Hz sine about 0
    step   to 0,        rest_s         final rest

The rests after each sine are steps to 0 (not holds), so every member stays inside
``|x_d| <= max(|step1_m|, |step2_m|, sine1_amp_m, sine4_amp_m)`` whatever the sine durations:
the family's box bounds alone keep it inside the stroke.

Positions in metres, durations in seconds (SI; units in the names).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

from hpea_analysis.params import TABLE1, HPEAInputError
from hpea_analysis.sim.scenarios import Scenario, Segment

__all__ = [
    "FamilyError",
    "ParameterBound",
    "TrajectoryFamily",
    "FAMILY_PARAMETERS",
    "DEFAULT_BOUNDS",
    "STROKE_MARGIN_M",
    "V1_PARAMETERS",
    "V1_BOUNDS",
    "FAMILIES",
    "v1_family",
    "family_kind",
    "member_theta",
    "sine_level_m",
    "SLOW_SINE_HZ",
    "FAST_SINE_HZ",
    "family_scenario",
    "default_family",
]

#: Frequencies of the two sines [Hz] (Section 4: "a 1 Hz sine wave, then a faster 4 Hz sine").
SLOW_SINE_HZ = 1.0
FAST_SINE_HZ = 4.0

#: Clearance kept between any family position bound and the end of the stroke L_S/2 [m]: the
#: linear controller overshoots steps (Figure 7), and x_d must stay inside the stroke.
STROKE_MARGIN_M = 0.01

#: Shortest allowed segment [s]: 20 plant steps of 0.5 ms; below it a segment is not a segment.
MIN_DURATION_S = 0.01

# Parameter name -> (kind, unit, description); kind "position" bounds must lie inside the stroke,
# "amplitude" bounds are >= 0 and inside the stroke, "duration" bounds are >= MIN_DURATION_S,
# "level" bounds lie in [-1, 1] (a fraction of the room the amplitude leaves), "count" bounds in
# [0.5, 4.5] (rounded to the nearest integer).
#: The wide family's parameters (the family of the shipped identification).
FAMILY_PARAMETERS: dict[str, tuple[str, str, str]] = {
    "n_steps": ("count", "1", "number of steps before the sines (rounded to the nearest integer, 1-4)"),
    "step1_m": ("position", "m", "target of the first step"),
    "step2_m": ("position", "m", "target of the second step (if n_steps >= 2)"),
    "step3_m": ("position", "m", "target of the third step (if n_steps >= 3)"),
    "step4_m": ("position", "m", "target of the fourth step (if n_steps = 4)"),
    "step_hold_s": ("duration", "s", "how long each step is held"),
    "sine1_amp_m": ("amplitude", "m", "amplitude of the 1 Hz sine"),
    "sine1_level_rel": ("level", "1", "level of the 1 Hz sine, as a fraction of L_S/2 - 20 mm - amplitude"),
    "sine1_s": ("duration", "s", "length of the 1 Hz sine"),
    "sine4_amp_m": ("amplitude", "m", "amplitude of the 4 Hz sine"),
    "sine4_level_rel": ("level", "1", "level of the 4 Hz sine, as a fraction of L_S/2 - 20 mm - amplitude"),
    "sine4_s": ("duration", "s", "length of the 4 Hz sine"),
    "pause_s": ("duration", "s", "hold at each sine's level before the sine"),
    "rest_s": ("duration", "s", "initial rest and final rest"),
}

#: The v1 (eight-parameter) family's parameters.
V1_PARAMETERS: dict[str, tuple[str, str, str]] = {
    "step1_m": ("position", "m", "target of the first step"),
    "step2_m": ("position", "m", "target of the second step"),
    "step_hold_s": ("duration", "s", "how long each of the three steps is held"),
    "sine1_amp_m": ("amplitude", "m", "amplitude of the 1 Hz sine"),
    "sine1_s": ("duration", "s", "length of the 1 Hz sine"),
    "sine4_amp_m": ("amplitude", "m", "amplitude of the 4 Hz sine"),
    "sine4_s": ("duration", "s", "length of the 4 Hz sine"),
    "rest_s": ("duration", "s", "initial rest, rest between the sines, final rest"),
}


@dataclass(frozen=True)
class ParameterBound:
    """Search interval of one family parameter.

    Parameters
    ----------
    name : str
        A key of :data:`FAMILY_PARAMETERS`.
    lower, upper : float
        Interval [unit]; ``lower == upper`` fixes the parameter (a reduced family).
    unit : str
        ``"m"`` or ``"s"``.
    reason : str
        Why the interval is what it is.
    """

    name: str
    lower: float
    upper: float
    unit: str
    reason: str

    @property
    def free(self) -> bool:
        """True unless the interval is a single point."""
        return self.upper > self.lower

    @property
    def span(self) -> float:
        return self.upper - self.lower


_HALF_STROKE_M = 0.5 * TABLE1.L_S
_POS_LIMIT_M = _HALF_STROKE_M - 2.0 * STROKE_MARGIN_M  # default bound: 20 mm inside the stroke

_STROKE_REASON = (f"|x_d| <= L_S/2 - {2 * STROKE_MARGIN_M * 1e3:g} mm = {_POS_LIMIT_M * 1e3:g} mm: "
                  "inside the stroke (Table 1) with room for the linear controller's overshoot")

#: The v1 family: (lower, upper, reason) per parameter.
V1_BOUNDS: dict[str, tuple[float, float, str]] = {
    "step1_m": (-_POS_LIMIT_M, _POS_LIMIT_M, _STROKE_REASON + "; either sign (the order is free)"),
    "step2_m": (-_POS_LIMIT_M, _POS_LIMIT_M, _STROKE_REASON + "; either sign (the order is free)"),
    "step_hold_s": (0.5, 3.0, "0.5 s: the linear controller needs about that to settle (Figure 7); "
                    "3 s: longer holds only add zero-error samples"),
    "sine1_amp_m": (0.01, _POS_LIMIT_M, "10 mm: a visible sine in Figures 4-7; upper: the stroke"),
    "sine1_s": (1.0, 5.0, "at least one cycle, at most five (Figures 4-7 show a few cycles)"),
    "sine4_amp_m": (0.005, _POS_LIMIT_M, "5 mm: a visible sine; upper: the stroke (at 4 Hz the "
                    "actuators saturate long before it)"),
    "sine4_s": (0.5, 5.0, "at least two cycles, at most twenty"),
    "rest_s": (0.25, 1.5, "0.25 s: a visible pause; 1.5 s: a long rest"),
}

_LEVEL_REASON = ("any level the amplitude leaves room for inside the stroke: -1 and 1 put the sine's "
                 "extreme at -/+ (L_S/2 - 20 mm)")
#: The wide family (the documented default): (lower, upper, reason) per parameter.
DEFAULT_BOUNDS: dict[str, tuple[float, float, str]] = {
    "n_steps": (0.5, 4.5, "1-4 steps (Section 4: \"step inputs\", plural); rounded to the nearest integer"),
    "step1_m": V1_BOUNDS["step1_m"][:2] + (_STROKE_REASON + "; either sign",),
    "step2_m": V1_BOUNDS["step2_m"][:2] + (_STROKE_REASON + "; either sign",),
    "step3_m": (-_POS_LIMIT_M, _POS_LIMIT_M, _STROKE_REASON + "; either sign"),
    "step4_m": (-_POS_LIMIT_M, _POS_LIMIT_M, _STROKE_REASON + "; either sign"),
    "step_hold_s": V1_BOUNDS["step_hold_s"],
    "sine1_amp_m": (0.005, _POS_LIMIT_M, "5 mm: a visible sine in Figures 4-7; upper: the stroke"),
    "sine1_level_rel": (-1.0, 1.0, _LEVEL_REASON),
    "sine1_s": V1_BOUNDS["sine1_s"],
    "sine4_amp_m": (0.002, _POS_LIMIT_M, "2 mm: still a sine on the plant's 0.5 ms grid; upper: the stroke"),
    "sine4_level_rel": (-1.0, 1.0, _LEVEL_REASON),
    "sine4_s": V1_BOUNDS["sine4_s"],
    "pause_s": (0.25, 1.5, "0.25 s: a visible pause; 1.5 s: a long rest"),
    "rest_s": (0.25, 1.5, "0.25 s: a visible pause; 1.5 s: a long rest"),
}

#: Family kind -> (parameters, bounds). ``"wide"`` is the default.
FAMILIES: dict[str, tuple[dict, dict]] = {"wide": (FAMILY_PARAMETERS, DEFAULT_BOUNDS),
                                          "v1": (V1_PARAMETERS, V1_BOUNDS)}


class FamilyError(HPEAInputError):
    """Invalid family bounds or family parameters (one-line message naming the parameter)."""


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _table(kind: str) -> dict:
    if kind not in FAMILIES:
        raise FamilyError(f"unknown family {kind!r} (known: {', '.join(FAMILIES)})")
    return FAMILIES[kind][0]


def _check_interval(name: str, lo, hi, half_stroke: float, kind_of_family: str = "wide") -> None:
    table = _table(kind_of_family)
    if name not in table:
        raise FamilyError(f"unknown family parameter {name!r} (known: {', '.join(table)})")
    kind, unit, _ = table[name]
    for which, v in (("lower", lo), ("upper", hi)):
        if not _finite(v):
            raise FamilyError(f"family bound {name}: {which} = {v!r} {unit} must be a finite number")
    if lo > hi:
        raise FamilyError(f"family bound {name}: lower {lo!r} {unit} > upper {hi!r} {unit}")
    limit = half_stroke - STROKE_MARGIN_M
    if kind in ("position", "amplitude") and max(abs(lo), abs(hi)) > limit:
        raise FamilyError(f"family bound {name}: [{lo!r}, {hi!r}] m leaves the stroke "
                          f"(|x_d| <= L_S/2 - {STROKE_MARGIN_M * 1e3:g} mm = {limit!r} m)")
    if kind == "amplitude" and lo < 0:
        raise FamilyError(f"family bound {name}: lower {lo!r} m must be >= 0 (an amplitude)")
    if kind == "duration" and lo < MIN_DURATION_S:
        raise FamilyError(f"family bound {name}: lower {lo!r} s must be >= {MIN_DURATION_S:g} s")
    if kind == "level" and max(abs(lo), abs(hi)) > 1.0:
        raise FamilyError(f"family bound {name}: [{lo!r}, {hi!r}] must lie in [-1, 1] (a fraction of "
                          "the room the amplitude leaves)")
    if kind == "count" and (lo < 0.5 or hi > 4.5):
        raise FamilyError(f"family bound {name}: [{lo!r}, {hi!r}] must lie in [0.5, 4.5] (1-4 steps)")


def family_kind(names) -> str:
    """``"wide"`` or ``"v1"``: the family whose parameter names are exactly ``names``."""
    keys = set(names)
    for kind, (table, _) in FAMILIES.items():
        if keys == set(table):
            return kind
    for kind, (table, _) in FAMILIES.items():  # name the problem against the closest family
        if keys & set(table) and len(keys ^ set(table)) <= len(table) // 2 + 2:
            missing = [k for k in table if k not in keys]
            unknown = [k for k in keys if k not in table]
            if unknown:
                raise FamilyError(f"unknown family parameter {unknown[0]!r} (known: {', '.join(table)})")
            raise FamilyError(f"family parameter {missing[0]!r} missing")
    raise FamilyError(f"parameters {sorted(keys)} are neither the wide family's nor the v1 family's")


def member_theta(row: Mapping) -> dict[str, float]:
    """The family parameters of a ``[[member]]`` / ``[best]`` table of a matching set file (the
    wide family's if all of its names are there, else the v1 family's); other keys ignored."""
    for kind in ("wide", "v1"):
        table = FAMILIES[kind][0]
        if all(k in row for k in table):
            return {k: float(row[k]) for k in table}
    raise FamilyError("a matching set member has neither the wide family's nor the v1 family's parameters")


@dataclass(frozen=True)
class TrajectoryFamily:
    """A trajectory family with a search interval per parameter.

    Parameters
    ----------
    bounds : tuple of ParameterBound
        One per parameter of the family ``kind`` (:data:`FAMILIES`), in that order.
    half_stroke_m : float
        L_S / 2 [m] the positions must stay inside (less :data:`STROKE_MARGIN_M`).
    kind : str
        ``"wide"`` (:data:`FAMILY_PARAMETERS`) or ``"v1"`` (:data:`V1_PARAMETERS`).
    """

    bounds: tuple = field(default_factory=tuple)
    half_stroke_m: float = _HALF_STROKE_M
    kind: str = "wide"

    def __post_init__(self):
        table = _table(self.kind)
        names = tuple(b.name for b in self.bounds)
        if names != tuple(table):
            raise FamilyError(f"family bounds must cover exactly {list(table)}, got {list(names)}")
        for b in self.bounds:
            _check_interval(b.name, b.lower, b.upper, self.half_stroke_m, self.kind)

    @classmethod
    def from_bounds(cls, overrides: Mapping[str, tuple] | None = None,
                    half_stroke_m: float = _HALF_STROKE_M, kind: str = "wide") -> "TrajectoryFamily":
        """The family ``kind``'s default bounds with some intervals replaced: ``{name: (lower, upper)}``.

        ``lower == upper`` fixes a parameter. Raises :class:`FamilyError` on an unknown name,
        a non-finite bound, lower > upper or a bound outside the stroke.
        """
        table, defaults = _table(kind), FAMILIES[kind][1]
        overrides = dict(overrides or {})
        for name, iv in overrides.items():
            if name not in table:
                raise FamilyError(f"unknown family parameter {name!r} (known: {', '.join(table)})")
            if not (isinstance(iv, (tuple, list)) and len(iv) == 2):
                raise FamilyError(f"family bound {name}: expected (lower, upper), got {iv!r}")
            _check_interval(name, iv[0], iv[1], half_stroke_m, kind)
        out = []
        for name, (lo, hi, reason) in defaults.items():
            unit = table[name][1]
            if name in overrides:
                lo, hi = (float(v) for v in overrides[name])
                reason = "set by the caller"
            out.append(ParameterBound(name, float(lo), float(hi), unit, reason))
        return cls(tuple(out), half_stroke_m, kind)

    @property
    def parameters(self) -> dict:
        """The family's parameter table (name -> kind, unit, description)."""
        return _table(self.kind)

    @property
    def names(self) -> tuple:
        return tuple(b.name for b in self.bounds)

    @property
    def free_names(self) -> tuple:
        """Names of the parameters with a non-degenerate interval (what a search varies)."""
        return tuple(b.name for b in self.bounds if b.free)

    def bound(self, name: str) -> ParameterBound:
        for b in self.bounds:
            if b.name == name:
                return b
        raise FamilyError(f"unknown family parameter {name!r}")

    def theta_from_unit(self, u) -> dict[str, float]:
        """Full ``theta`` from coordinates ``u`` in [0, 1] of the free parameters (in order)."""
        free = self.free_names
        if len(u) != len(free):
            raise FamilyError(f"expected {len(free)} unit coordinates for {list(free)}, got {len(u)}")
        it = iter(u)
        theta = {}
        for b in self.bounds:
            theta[b.name] = b.lower + float(next(it)) * b.span if b.free else b.lower
        return theta

    def unit_from_theta(self, theta: Mapping[str, float]) -> list[float]:
        """Inverse of :meth:`theta_from_unit` (free parameters only)."""
        return [(float(theta[b.name]) - b.lower) / b.span for b in self.bounds if b.free]

    def contains(self, theta: Mapping[str, float]) -> bool:
        return all(b.lower <= float(theta[b.name]) <= b.upper for b in self.bounds)

    def describe(self) -> list[dict]:
        """JSON-able bounds: name, lower, upper, unit, free, reason."""
        return [{"name": b.name, "lower": b.lower, "upper": b.upper, "unit": b.unit,
                 "free": b.free, "reason": b.reason} for b in self.bounds]


def default_family() -> TrajectoryFamily:
    """The documented wide family of :data:`DEFAULT_BOUNDS`."""
    return TrajectoryFamily.from_bounds()


def v1_family() -> TrajectoryFamily:
    """The documented v1 family of :data:`V1_BOUNDS`."""
    return TrajectoryFamily.from_bounds(kind="v1")


def _n_steps(v: float) -> int:
    return int(min(4, max(1, math.floor(float(v) + 0.5))))


def sine_level_m(level_rel: float, amp_m: float, half_stroke_m: float = _HALF_STROKE_M) -> float:
    """The level [m] a wide-family sine oscillates about: ``level_rel`` times the room the
    amplitude leaves inside ``|x_d| <= L_S/2 - 2 STROKE_MARGIN_M``."""
    return float(level_rel) * max(0.0, half_stroke_m - 2.0 * STROKE_MARGIN_M - float(amp_m))


def family_scenario(theta: Mapping[str, float], name: str = "paper_identified",
                    description: str = "") -> Scenario:
    """The member of the family at ``theta``: a value for every :data:`FAMILY_PARAMETERS` key
    (the wide family) or for every :data:`V1_PARAMETERS` key (the v1 family).

    Raises
    ------
    FamilyError
        A missing, unknown or non-finite parameter, or a position outside the stroke.
    """
    kind = family_kind(theta.keys())
    for k in theta:
        _check_interval(k, theta[k], theta[k], _HALF_STROKE_M, kind)
    th = {k: float(v) for k, v in theta.items()}
    if kind == "v1":
        return _v1_scenario(th, name, description)
    rest, hold, pause = th["rest_s"], th["step_hold_s"], th["pause_s"]
    n = _n_steps(th["n_steps"])
    lv1 = sine_level_m(th["sine1_level_rel"], th["sine1_amp_m"])
    lv4 = sine_level_m(th["sine4_level_rel"], th["sine4_amp_m"])
    segs = [Segment("hold", rest, label="rest")]
    segs += [Segment("step", hold, to=th[f"step{k}_m"], label=f"step {k}") for k in range(1, n + 1)]
    segs += [Segment("step", pause, to=lv1, label="to 1 Hz level"),
             Segment("sine", th["sine1_s"], amplitude=th["sine1_amp_m"], frequency=SLOW_SINE_HZ,
                     label="sine 1 Hz"),
             Segment("step", pause, to=lv4, label="pause"),
             Segment("sine", th["sine4_s"], amplitude=th["sine4_amp_m"], frequency=FAST_SINE_HZ,
                     label="sine 4 Hz"),
             Segment("step", rest, to=0.0, label="end")]
    if not description:
        steps = ", ".join(f"{th[f'step{k}_m'] * 1e3:.1f}" for k in range(1, n + 1))
        description = (f"steps to {steps} mm; 1 Hz sine of {th['sine1_amp_m'] * 1e3:.1f} mm about "
                       f"{lv1 * 1e3:.1f} mm; 4 Hz sine of {th['sine4_amp_m'] * 1e3:.1f} mm about "
                       f"{lv4 * 1e3:.1f} mm (wide family)")
    return Scenario(tuple(segs), 0.0, name, description)


def _v1_scenario(th: dict, name: str, description: str) -> Scenario:
    rest, hold = th["rest_s"], th["step_hold_s"]
    segs = (
        Segment("hold", rest, label="rest"),
        Segment("step", hold, to=th["step1_m"], label="step 1"),
        Segment("step", hold, to=th["step2_m"], label="step 2"),
        Segment("step", hold, to=0.0, label="step 0"),
        Segment("sine", th["sine1_s"], amplitude=th["sine1_amp_m"], frequency=SLOW_SINE_HZ,
                label="sine 1 Hz"),
        Segment("step", rest, to=0.0, label="pause"),
        Segment("sine", th["sine4_s"], amplitude=th["sine4_amp_m"], frequency=FAST_SINE_HZ,
                label="sine 4 Hz"),
        Segment("step", rest, to=0.0, label="end"),
    )
    if not description:
        description = (f"steps to {th['step1_m'] * 1e3:.1f}, {th['step2_m'] * 1e3:.1f}, 0 mm; "
                       f"1 Hz sine of {th['sine1_amp_m'] * 1e3:.1f} mm; "
                       f"4 Hz sine of {th['sine4_amp_m'] * 1e3:.1f} mm (family of issue 17)")
    return Scenario(segs, 0.0, name, description)
