"""A parameterized family of paper-shaped reference trajectories (issue 17).

Section 4 of the paper says only that its reference is "made up of step inputs, a 1 Hz sine
wave, then a faster 4 Hz sine wave" and that it "led to multiple saturations of the valve
commands and electric actuator force". This module turns that sentence into a family of
:class:`~hpea_analysis.sim.scenarios.Scenario` objects with eight real parameters ``theta``;
:mod:`hpea_analysis.analysis.identify` searches it for the members whose linear-controller run
reproduces the paper's Table 2 figures.

The shape (every member, in this order)::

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
# "amplitude" bounds are >= 0 and inside the stroke, "duration" bounds are >= MIN_DURATION_S.
FAMILY_PARAMETERS: dict[str, tuple[str, str, str]] = {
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

#: The documented default family: (lower, upper, reason) per parameter.
DEFAULT_BOUNDS: dict[str, tuple[float, float, str]] = {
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


class FamilyError(HPEAInputError):
    """Invalid family bounds or family parameters (one-line message naming the parameter)."""


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_interval(name: str, lo, hi, half_stroke: float) -> None:
    if name not in FAMILY_PARAMETERS:
        raise FamilyError(f"unknown family parameter {name!r} (known: {', '.join(FAMILY_PARAMETERS)})")
    kind, unit, _ = FAMILY_PARAMETERS[name]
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


@dataclass(frozen=True)
class TrajectoryFamily:
    """The trajectory family with a search interval per parameter.

    Parameters
    ----------
    bounds : tuple of ParameterBound
        One per :data:`FAMILY_PARAMETERS` entry, in that order.
    half_stroke_m : float
        L_S / 2 [m] the positions must stay inside (less :data:`STROKE_MARGIN_M`).
    """

    bounds: tuple = field(default_factory=tuple)
    half_stroke_m: float = _HALF_STROKE_M

    def __post_init__(self):
        names = tuple(b.name for b in self.bounds)
        if names != tuple(FAMILY_PARAMETERS):
            raise FamilyError(f"family bounds must cover exactly {list(FAMILY_PARAMETERS)}, got {list(names)}")
        for b in self.bounds:
            _check_interval(b.name, b.lower, b.upper, self.half_stroke_m)

    @classmethod
    def from_bounds(cls, overrides: Mapping[str, tuple] | None = None,
                    half_stroke_m: float = _HALF_STROKE_M) -> "TrajectoryFamily":
        """The default family with some intervals replaced: ``{name: (lower, upper)}``.

        ``lower == upper`` fixes a parameter. Raises :class:`FamilyError` on an unknown name,
        a non-finite bound, lower > upper or a bound outside the stroke.
        """
        overrides = dict(overrides or {})
        for name, iv in overrides.items():
            if name not in FAMILY_PARAMETERS:
                raise FamilyError(f"unknown family parameter {name!r} (known: {', '.join(FAMILY_PARAMETERS)})")
            if not (isinstance(iv, (tuple, list)) and len(iv) == 2):
                raise FamilyError(f"family bound {name}: expected (lower, upper), got {iv!r}")
            _check_interval(name, iv[0], iv[1], half_stroke_m)
        out = []
        for name, (lo, hi, reason) in DEFAULT_BOUNDS.items():
            unit = FAMILY_PARAMETERS[name][1]
            if name in overrides:
                lo, hi = (float(v) for v in overrides[name])
                reason = "set by the caller"
            out.append(ParameterBound(name, float(lo), float(hi), unit, reason))
        return cls(tuple(out), half_stroke_m)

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
    """The documented family of :data:`DEFAULT_BOUNDS`."""
    return TrajectoryFamily.from_bounds()


def family_scenario(theta: Mapping[str, float], name: str = "paper_identified",
                    description: str = "") -> Scenario:
    """The member of the family at ``theta`` (a value for every :data:`FAMILY_PARAMETERS` key).

    Raises
    ------
    FamilyError
        A missing, unknown or non-finite parameter, or a position outside the stroke.
    """
    for k in theta:
        if k not in FAMILY_PARAMETERS:
            raise FamilyError(f"unknown family parameter {k!r} (known: {', '.join(FAMILY_PARAMETERS)})")
    for k in FAMILY_PARAMETERS:
        if k not in theta:
            raise FamilyError(f"family parameter {k!r} missing")
        _check_interval(k, theta[k], theta[k], _HALF_STROKE_M)
    th = {k: float(v) for k, v in theta.items()}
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
