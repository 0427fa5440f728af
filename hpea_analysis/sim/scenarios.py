"""Reference trajectories as data: scenarios of segments (TOML) and tabulated references (CSV).

Section 4 of the paper says only that the reference is "made up of step inputs, a 1 Hz sine
wave, then a faster 4 Hz sine wave" and that it "led to multiple saturations of the valve
commands and electric actuator force". Amplitudes and durations are not given, so the
trajectory is data here, never code:

* a :class:`Scenario` is a start position and a list of :class:`Segment` (``step``, ``sine``,
  ``hold``), read from TOML by :func:`load_scenario`;
* a :class:`TabulatedReference` is a CSV of ``t, x_d`` (optionally ``v_d``, ``a_d``) read by
  :func:`load_reference_csv`;
* both sample to a :class:`Reference` on a uniform grid (the plant step) with ``x_d``, ``v_d``
  and ``a_d``, which is what the closed loop (:mod:`hpea_analysis.sim.loop`) consumes.

Segment semantics (positions in metres, durations in seconds, frequencies in hertz):

``step``
    At the segment start ``x_d`` jumps to ``to_m`` (absolute) and stays there for
    ``duration_s``. Its velocity and acceleration are zero: the impulse of a step cannot be
    applied by a sampled controller, so the feedforward of (26) and the MPC previews see a
    position jump only.
``hold``
    ``x_d`` keeps the value it had at the end of the previous segment.
``sine``
    ``x_d = level + amplitude_m sin(2 pi frequency_hz (t - t_start))`` with ``level`` the value
    at the segment start; ``v_d`` and ``a_d`` are its exact derivatives. A sine that does not
    end on a whole number of cycles leaves ``x_d`` where it ended.

Every input error raises :class:`ScenarioError` naming the file, the segment or row, the field
and the value; the CLI maps it to exit status 2 before anything is simulated.

Only this module (and :mod:`hpea_analysis.params`) reads input files.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from hpea_analysis.params import HPEAInputError, read_toml
from hpea_analysis.sim.limits import MAX_DURATION_S

__all__ = [
    "ScenarioError",
    "Segment",
    "Scenario",
    "Reference",
    "TabulatedReference",
    "SEGMENT_KINDS",
    "PAPER_AMPLITUDE_M",
    "PAPER_FAST_RATIO",
    "paper_scenario",
    "load_scenario",
    "scenario_from_mapping",
    "scenario_to_toml",
    "load_reference_csv",
    "reference_csv_text",
    "scenario_breakpoints",
    "reference_exports",
    "check_bandwidth",
    "JUMP_SPEED_M_S",
    "ALIAS_TOL_M",
    "NYQUIST_TOL_M",
    "as_reference",
]

SEGMENT_KINDS = ("step", "sine", "hold")

#: Default amplitude of the paper-like scenario [m] (see :func:`paper_scenario`).
PAPER_AMPLITUDE_M = 0.05
#: Amplitude of the 4 Hz sine relative to the step / 1 Hz amplitude (see :func:`paper_scenario`).
PAPER_FAST_RATIO = 0.4

# Grid-boundary tolerance [s]: a sample within this of a segment boundary belongs to the
# later segment (segment boundaries are sums of decimal durations, not exact binary floats).
_T_EPS = 1e-9


class ScenarioError(HPEAInputError):
    """A scenario file, reference CSV or in-memory scenario is invalid (message names it)."""


# ---------------------------------------------------------------------------- segments

# Allowed keys per segment type, in the TOML spelling (units in the key names).
_KEYS = {
    "step": {"type", "to_m", "duration_s", "label"},
    "hold": {"type", "duration_s", "label"},
    "sine": {"type", "amplitude_m", "frequency_hz", "duration_s", "label"},
}
_REQUIRED = {
    "step": ("to_m", "duration_s"),
    "hold": ("duration_s",),
    "sine": ("amplitude_m", "frequency_hz", "duration_s"),
}


def _sample_count(duration: float, dt: float, what: str) -> int:
    """Number of sampling steps ``round(duration/dt)`` (>= 1), or a ScenarioError naming ``what``."""
    if not (_finite_number(dt) and dt > 0):
        raise ScenarioError(f"sampling step dt = {dt!r} s must be > 0")
    n = int(round(duration / dt))
    if n < 1:
        raise ScenarioError(f"{what}: duration {duration:g} s is shorter than one sample ({dt:g} s)")
    return n


def _finite_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Segment:
    """One piece of a reference trajectory.

    Parameters
    ----------
    kind : {"step", "sine", "hold"}
        Segment type (see the module docstring for the semantics).
    duration : float
        Length of the segment [s], > 0.
    to : float
        Step target position [m] (``step`` only).
    amplitude : float
        Sine amplitude [m] (``sine`` only; may be negative, which flips the phase).
    frequency : float
        Sine frequency [Hz], > 0 (``sine`` only).
    label : str
        Name used in per-segment metrics and plots (default: derived from the type).
    """

    kind: str
    duration: float
    to: float = 0.0
    amplitude: float = 0.0
    frequency: float = 0.0
    label: str = ""

    def __post_init__(self):
        where = f"segment {self.label or self.kind!r}"
        if self.kind not in SEGMENT_KINDS:
            raise ScenarioError(f"{where}: unknown segment type {self.kind!r} "
                                f"(expected one of {list(SEGMENT_KINDS)})")
        for name in ("duration", "to", "amplitude", "frequency"):
            v = getattr(self, name)
            if not _finite_number(v):
                raise ScenarioError(f"{where}: {name} = {v!r} must be a finite number")
        if not self.duration > 0:
            raise ScenarioError(f"{where}: duration = {self.duration!r} s must be > 0")
        if self.kind == "sine" and not self.frequency > 0:
            raise ScenarioError(f"{where}: frequency = {self.frequency!r} Hz must be > 0")
        if not isinstance(self.label, str):
            raise ScenarioError(f"{where}: label = {self.label!r} must be a string")

    @property
    def name(self) -> str:
        """Label, or a description such as ``"sine 4 Hz"``."""
        if self.label:
            return self.label
        if self.kind == "step":
            return f"step to {self.to * 1e3:g} mm"
        if self.kind == "sine":
            return f"sine {self.frequency:g} Hz"
        return "hold"

    def end_level(self, level: float) -> float:
        """``x_d`` at the end of the segment when it starts at ``level`` [m]."""
        if self.kind == "step":
            return self.to
        if self.kind == "sine":
            return level + self.amplitude * math.sin(2.0 * math.pi * self.frequency * self.duration)
        return level

    def evaluate(self, tau: np.ndarray, level: float):
        """``(x_d, v_d, a_d)`` at local times ``tau`` in [0, duration) from a start ``level``."""
        tau = np.asarray(tau, dtype=float)
        if self.kind == "step":
            return np.full_like(tau, self.to), np.zeros_like(tau), np.zeros_like(tau)
        if self.kind == "hold":
            return np.full_like(tau, level), np.zeros_like(tau), np.zeros_like(tau)
        w = 2.0 * math.pi * self.frequency
        s, c = np.sin(w * tau), np.cos(w * tau)
        A = self.amplitude
        return level + A * s, A * w * c, -A * w * w * s

    def scaled(self, factor: float) -> "Segment":
        """The segment with every position (step target, amplitude) multiplied by ``factor``."""
        return Segment(self.kind, self.duration, self.to * factor, self.amplitude * factor,
                       self.frequency, self.label)

    def time_scaled(self, factor: float) -> "Segment":
        """The segment with its duration multiplied by ``factor`` (frequencies unchanged)."""
        return Segment(self.kind, self.duration * factor, self.to, self.amplitude, self.frequency,
                       self.label)

    def to_mapping(self) -> dict[str, Any]:
        """The TOML form of the segment (keys with units)."""
        d: dict[str, Any] = {"type": self.kind}
        if self.kind == "step":
            d["to_m"] = self.to
        if self.kind == "sine":
            d["amplitude_m"] = self.amplitude
            d["frequency_hz"] = self.frequency
        d["duration_s"] = self.duration
        if self.label:
            d["label"] = self.label
        return d


# ---------------------------------------------------------------------------- reference

@dataclass(frozen=True, eq=False)
class Reference:
    """A reference trajectory sampled on a uniform grid ``t = k dt``, k = 0..N.

    Parameters
    ----------
    dt : float
        Grid step [s] (the plant step in a closed-loop run).
    x_d, v_d, a_d : ndarray
        Desired position [m], velocity [m/s] and acceleration [m/s^2], shape (N + 1,).
    segment : ndarray of int
        Index into ``labels`` of the segment each sample belongs to.
    labels : tuple of str
        Segment names (one ``"reference"`` segment for a CSV).
    source : str
        Where the reference came from (scenario name or CSV path).
    rest_position : float, optional
        Where the plant rests before t = 0 [m]: a scenario's ``start`` (so a step at t = 0 is a
        step), a CSV's first ``x_d``; default ``x_d[0]``.
    """

    dt: float
    x_d: np.ndarray
    v_d: np.ndarray
    a_d: np.ndarray
    segment: np.ndarray
    labels: tuple
    source: str = ""
    rest_position: float | None = None

    def __post_init__(self):
        n = len(self.x_d)
        for name in ("x_d", "v_d", "a_d", "segment"):
            a = getattr(self, name)
            if np.ndim(a) != 1 or len(a) != n:
                raise ScenarioError(f"reference {self.source!r}: {name} must be 1-D of length {n}")
        if n < 2:
            raise ScenarioError(f"reference {self.source!r}: needs at least two samples, got {n}")
        if self.rest_position is None:
            object.__setattr__(self, "rest_position", float(self.x_d[0]))
        elif not _finite_number(self.rest_position):
            raise ScenarioError(f"reference {self.source!r}: rest_position = {self.rest_position!r} "
                                "must be a finite number")
        for name in ("x_d", "v_d", "a_d"):
            a = np.asarray(getattr(self, name))
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise ScenarioError(f"reference {self.source!r}: {name} is not finite at sample "
                                    f"{int(bad[0])} (t = {bad[0] * self.dt:g} s): {float(a[bad[0]])!r}")

    @property
    def n_samples(self) -> int:
        return len(self.x_d)

    @property
    def t(self) -> np.ndarray:
        """Sample times [s]."""
        return np.arange(self.n_samples) * self.dt

    @property
    def duration(self) -> float:
        """Length of the trajectory [s]."""
        return (self.n_samples - 1) * self.dt

    def window(self, k: int, stride: int, count: int):
        """Samples ``k, k + stride, ..., k + (count - 1) stride`` (beyond the end: the last
        position held with zero velocity and acceleration). Returns ``(x_d, v_d, a_d)``."""
        last = k + stride * (count - 1)
        if 0 <= k and last < self.n_samples:  # the whole window inside (the common case)
            sl = slice(k, last + 1, stride)
            return self.x_d[sl].copy(), self.v_d[sl].copy(), self.a_d[sl].copy()
        idx = k + stride * np.arange(count)
        inside = idx < self.n_samples
        idx_c = np.minimum(idx, self.n_samples - 1)
        x = self.x_d[idx_c]
        v = np.where(inside, self.v_d[idx_c], 0.0)
        a = np.where(inside, self.a_d[idx_c], 0.0)
        return x, v, a

    def reference(self, dt: float) -> "Reference":
        """This reference on grid ``dt`` (itself if the grid matches; else linear interpolation)."""
        if abs(dt - self.dt) <= 1e-12 * max(dt, self.dt):
            return self
        tab = TabulatedReference(self.t, self.x_d, self.v_d, self.a_d, self.source)
        out = tab.reference(dt)
        return Reference(out.dt, out.x_d, out.v_d, out.a_d, out.segment, out.labels, out.source,
                         self.rest_position)

    def segment_bounds(self) -> list[tuple[str, int, int]]:
        """``(label, first sample, last sample + 1)`` for each contiguous run of a segment."""
        out = []
        seg = np.asarray(self.segment)
        start = 0
        for i in range(1, len(seg) + 1):
            if i == len(seg) or seg[i] != seg[start]:
                out.append((self.labels[int(seg[start])], start, i))
                start = i
        return out

    def max_abs_position(self) -> float:
        """Largest |x_d| including the rest position [m]."""
        return float(max(np.max(np.abs(self.x_d)), abs(self.rest_position)))


# ---------------------------------------------------------------------------- scenario

@dataclass(frozen=True)
class Scenario:
    """A reference trajectory as data: a start position and segments.

    Parameters
    ----------
    segments : tuple of Segment
        At least one segment.
    start : float
        ``x_d`` before the first segment [m]; the plant starts at rest there.
    name, description : str
        For reports.
    """

    segments: tuple
    start: float = 0.0
    name: str = "scenario"
    description: str = ""

    def __post_init__(self):
        if not isinstance(self.segments, tuple):
            object.__setattr__(self, "segments", tuple(self.segments))
        if len(self.segments) == 0:
            raise ScenarioError(f"scenario {self.name!r}: no segments (needs at least one)")
        for s in self.segments:
            if not isinstance(s, Segment):
                raise ScenarioError(f"scenario {self.name!r}: {s!r} is not a Segment")
        if not _finite_number(self.start):
            raise ScenarioError(f"scenario {self.name!r}: start = {self.start!r} must be a finite number")
        if self.duration > MAX_DURATION_S:
            i = max(range(len(self.segments)), key=lambda j: self.segments[j].duration)
            seg = self.segments[i]
            raise ScenarioError(f"scenario {self.name!r}: segment {i + 1} ({seg.name!r}): duration_s = "
                                f"{seg.duration:g}: the scenario lasts {self.duration:g} s, beyond "
                                f"the longest run allowed, {MAX_DURATION_S:g} s "
                                "(hpea_analysis.sim.limits.MAX_DURATION_S)")

    @property
    def duration(self) -> float:
        """Total length [s]."""
        return float(sum(s.duration for s in self.segments))

    @property
    def boundaries(self) -> np.ndarray:
        """Segment start times and the end time [s], shape (n_segments + 1,)."""
        return np.concatenate([[0.0], np.cumsum([s.duration for s in self.segments])])

    def scaled(self, factor: float) -> "Scenario":
        """Every position (start, step targets, sine amplitudes) multiplied by ``factor``."""
        if not _finite_number(factor):
            raise ScenarioError(f"scale factor {factor!r} must be a finite number")
        return Scenario(tuple(s.scaled(factor) for s in self.segments), self.start * factor,
                        f"{self.name} x{factor:g}", self.description)

    def time_scaled(self, factor: float) -> "Scenario":
        """Every segment's duration multiplied by ``factor`` (a shorter run for quick reports)."""
        if not (_finite_number(factor) and factor > 0):
            raise ScenarioError(f"time scale factor {factor!r} must be a positive number")
        return Scenario(tuple(s.time_scaled(factor) for s in self.segments), self.start,
                        f"{self.name} (durations x{factor:g})", self.description)

    def reference(self, dt: float) -> Reference:
        """Sample on ``t = k dt``, k = 0..round(duration/dt), with exact sine derivatives.

        The sample at a segment boundary belongs to the later segment (a step is applied at its
        start time); the final sample ``t = duration`` takes the last segment's end value.
        """
        check_bandwidth(self, dt, "plant grid")
        n = _sample_count(self.duration, dt, f"scenario {self.name!r}")
        t = np.arange(n + 1) * dt
        bnd = self.boundaries
        idx = np.searchsorted(bnd, t + _T_EPS, side="right") - 1
        idx = np.clip(idx, 0, len(self.segments) - 1)
        x = np.empty(n + 1); v = np.empty(n + 1); a = np.empty(n + 1)
        level = self.start
        for i, seg in enumerate(self.segments):
            m = idx == i
            if np.any(m):
                tau = np.clip(t[m] - bnd[i], 0.0, None)
                x[m], v[m], a[m] = seg.evaluate(tau, level)
            level = seg.end_level(level)
        labels = _unique_labels([s.name for s in self.segments])
        return Reference(float(dt), x, v, a, idx.astype(np.int64), tuple(labels), self.name,
                         float(self.start))

    def to_mapping(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name}
        if self.description:
            d["description"] = self.description
        d["start_m"] = self.start
        d["segment"] = [s.to_mapping() for s in self.segments]
        return d


def _unique_labels(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for n in names:
        if n in seen:
            seen[n] += 1
            out.append(f"{n} ({seen[n]})")
        else:
            seen[n] = 1
            out.append(n)
    return out


def paper_scenario(amplitude_m: float = PAPER_AMPLITUDE_M,
                   fast_ratio: float = PAPER_FAST_RATIO) -> Scenario:
    """The paper-like reference of Section 4: steps, a 1 Hz sine, then a 4 Hz sine.

    The paper gives neither amplitudes nor durations. The default is chosen from the
    actuator limits, not from the paper's results (with A = ``amplitude_m``):

    * steps 0 -> +A -> -A -> 0, held 1.5 s each (long enough for every controller to come to
      rest, Figure 8);
    * three cycles of a 1 Hz sine of amplitude A: peak inertial force
      ``m_L A (2 pi)^2 = 19.7 N`` at A = 50 mm, well inside the pneumatic range;
    * eight cycles of a 4 Hz sine of amplitude ``fast_ratio * A`` (20 mm by default):
      peak inertial force ``m_L (0.4 A)(8 pi)^2 = 126 N``, with viscous and Coulomb friction a
      peak need of 141 N against an available F_p + F_e of [-155, +179] N: near the limit, so
      the valves saturate (Section 4: "multiple saturations"). At the same amplitude A as the
      steps the 4 Hz sine would need 316 N of inertial force alone, twice what the actuators
      can give, and every controller would merely saturate.

    A = 50 mm keeps the largest step (100 mm) and its overshoot inside the +/-150 mm stroke.
    ``amplitude_m`` scales every position (the amplitude family of the sensitivity study).

    Parameters
    ----------
    amplitude_m : float
        Step and 1 Hz amplitude A [m].
    fast_ratio : float
        4 Hz amplitude as a fraction of A.
    """
    A = float(amplitude_m)
    # 12 significant digits: 0.4 * 0.05 is 0.020000000000000004 in binary; the TOML says 0.02
    Af = float(f"{float(fast_ratio) * A:.12g}")
    segs = (
        Segment("hold", 0.5, label="rest"),
        Segment("step", 1.5, to=A, label="step +A"),
        Segment("step", 1.5, to=-A, label="step -A"),
        Segment("step", 1.5, to=0.0, label="step 0"),
        Segment("sine", 3.0, amplitude=A, frequency=1.0, label="sine 1 Hz"),
        Segment("hold", 0.5, label="pause"),
        Segment("sine", 2.0, amplitude=Af, frequency=4.0, label="sine 4 Hz"),
        Segment("hold", 0.5, label="end"),
    )
    return Scenario(segs, 0.0, "paper",
                    f"steps of {A * 1e3:g} mm, 1 Hz sine of {A * 1e3:g} mm, "
                    f"4 Hz sine of {Af * 1e3:g} mm (Section 4; amplitudes our choice)")


# ---------------------------------------------------------------------------- TOML

_TOP_KEYS = {"name", "description", "start_m", "segment"}


def scenario_from_mapping(data: Mapping[str, Any], origin: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from its TOML form, validating every key and value.

    The form is::

        name = "paper"
        start_m = 0.0
        [[segment]]
        type = "step"        # step | sine | hold
        to_m = 0.05
        duration_s = 1.5
    """
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{origin}: expected a table at the top level")
    for k in data:
        if k not in _TOP_KEYS:
            raise ScenarioError(f"{origin}: unknown key {k!r} (allowed: {sorted(_TOP_KEYS)})")
    name = data.get("name", Path(origin).stem if origin else "scenario")
    if not isinstance(name, str):
        raise ScenarioError(f"{origin}: name = {name!r} must be a string")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ScenarioError(f"{origin}: description = {desc!r} must be a string")
    start = data.get("start_m", 0.0)
    if not _finite_number(start):
        raise ScenarioError(f"{origin}: start_m = {start!r} must be a finite number [m]")
    raw = data.get("segment")
    if raw is None:
        raise ScenarioError(f"{origin}: no [[segment]] entries (a scenario needs at least one)")
    if not isinstance(raw, list) or len(raw) == 0:
        raise ScenarioError(f"{origin}: 'segment' must be a non-empty array of tables ([[segment]])")
    segs = []
    for i, s in enumerate(raw, start=1):
        segs.append(_segment_from_mapping(s, f"{origin}: segment {i}"))
    return Scenario(tuple(segs), float(start), name, desc)


def _segment_from_mapping(s, where: str) -> Segment:
    if not isinstance(s, Mapping):
        raise ScenarioError(f"{where}: expected a table, got {s!r}")
    kind = s.get("type")
    if kind is None:
        raise ScenarioError(f"{where}: missing 'type' (one of {list(SEGMENT_KINDS)})")
    if kind not in SEGMENT_KINDS:
        raise ScenarioError(f"{where}: unknown segment type {kind!r} (expected one of {list(SEGMENT_KINDS)})")
    where = f"{where} ({kind})"
    for k in s:
        if k not in _KEYS[kind]:
            raise ScenarioError(f"{where}: unknown key {k!r} (allowed: {sorted(_KEYS[kind])})")
    for k in _REQUIRED[kind]:
        if k not in s:
            raise ScenarioError(f"{where}: missing {k!r}")
    for k in _REQUIRED[kind]:
        v = s[k]
        if not _finite_number(v):
            raise ScenarioError(f"{where}: {k} = {v!r} must be a finite number")
    d = float(s["duration_s"])
    if not d > 0:
        raise ScenarioError(f"{where}: duration_s = {s['duration_s']!r} must be > 0")
    if kind == "sine" and not float(s["frequency_hz"]) > 0:
        raise ScenarioError(f"{where}: frequency_hz = {s['frequency_hz']!r} must be > 0")
    label = s.get("label", "")
    if not isinstance(label, str):
        raise ScenarioError(f"{where}: label = {label!r} must be a string")
    return Segment(kind, d, to=float(s.get("to_m", 0.0)), amplitude=float(s.get("amplitude_m", 0.0)),
                   frequency=float(s.get("frequency_hz", 0.0)), label=label)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file (see :func:`scenario_from_mapping` for the format).

    Raises
    ------
    ScenarioError
        Unreadable file, bad TOML, unknown key or segment type, missing field, non-finite or
        out-of-range value (non-positive duration or frequency).
    """
    data = read_toml(path, ScenarioError, "scenario file")
    return scenario_from_mapping(data, origin=str(path))


def scenario_to_toml(sc: Scenario) -> str:
    """TOML text of a scenario (inverse of :func:`scenario_from_mapping`); numbers as floats."""
    import tomli_w

    def num(v):
        return v if isinstance(v, str) else float(v)

    d = {k: ([{kk: num(vv) for kk, vv in seg.items()} for seg in v] if k == "segment" else num(v))
         for k, v in sc.to_mapping().items()}
    return tomli_w.dumps(d)


# ---------------------------------------------------------------------------- CSV

_CSV_REQUIRED = ("t", "x_d")
_CSV_OPTIONAL = ("v_d", "a_d")


#: A change between two consecutive CSV rows faster than this is a jump (a step), not a
#: motion [m/s]: 2.5x the terminal velocity (F_p_max + F_e_max) / C_v = 4.0 m/s of the Table 1
#: plant, so no motion the actuator can make is mistaken for a step, while a step written as
#: two rows (0.1 ms apart: 500 m/s; one row per plant step: 100 m/s for a 50 mm step) is one.
JUMP_SPEED_M_S = 10.0
#: Largest deviation [m] between a CSV's rows and the reference read back from the plant grid
#: (linear between grid samples) before the rows count as aliased (content the grid cannot hold):
#: 10 um, two orders below the tracking errors the suite measures (mm).
ALIAS_TOL_M = 1e-5
#: Largest amplitude [m] of a CSV reference's content at or above a controller's Nyquist
#: frequency 1/(2 T_s) (Hann-windowed FFT of each smooth piece as read, linear trend removed)
#: before it is refused as aliased: 0.1 mm, an order below the tracking errors (mm) and an
#: order above the interpolant's own corners (1.1e-5 m measured at 60 Hz for the paper
#: scenario's 4 Hz sine given by 16 rows a cycle, :func:`scenario_breakpoints`).
NYQUIST_TOL_M = 1e-4


@dataclass(frozen=True, eq=False)
class TabulatedReference:
    """A reference given at arbitrary increasing times (a CSV); how it is read onto the grid.

    The rows are breakpoints of ``x_d(t)``, read onto the plant grid ``t = k dt`` so that a step
    in a CSV behaves like a step in a scenario:

    1. **Jumps.** Two consecutive rows whose change is faster than :data:`JUMP_SPEED_M_S`
       (``|x_{i+1} - x_i| > JUMP_SPEED_M_S (t_{i+1} - t_i)``) are a step at ``t_{i+1}``: grid
       samples before ``t_{i+1}`` hold ``x_i``, the sample at ``t_{i+1}`` has the new value
       (as a scenario step applies at its start time), and ``v_d = a_d = 0`` over the gap (the
       impulse of a step is not fed forward, as for a ``step`` segment).
    2. **Smooth pieces.** Between jumps, ``x_d`` is the shape-preserving piecewise cubic
       Hermite interpolant of the rows (PCHIP, ``scipy.interpolate.PchipInterpolator``: C1,
       exact on straight lines, monotone between monotone rows, so flat holds stay flat and
       a corner into or out of a hold never overshoots what the rows say); ``v_d`` and
       ``a_d`` are its first and second derivatives at the grid times. A single row between
       two jumps is a constant. The price of shape preservation: at a sampled extremum PCHIP
       sets the slope to zero, so on smooth oscillating rows ``a_d`` is off near the
       extrema (measured on a 1 Hz sine from 1 kHz rows: ``x_d`` within 1e-7 m, ``v_d``
       within 2e-3 of its amplitude, ``a_d`` up to 1.25 times its amplitude within one row
       of a peak); give an ``a_d`` column where the feedforward of (26) matters.
    3. **Given columns override.** A ``v_d`` or ``a_d`` column is read as given (linear
       interpolation between rows); with ``v_d`` given and no ``a_d``, ``a_d`` is the
       derivative of the PCHIP interpolant of ``v_d``.

    ``t_end`` is rounded to the grid (``round(t_end / dt)`` steps). Rows denser than the grid
    whose content the grid cannot hold (the rows differ by more than :data:`ALIAS_TOL_M` from
    the grid samples read back linearly) are refused naming the row (:meth:`reference`).
    """

    t: np.ndarray
    x_d: np.ndarray
    v_d: np.ndarray | None = None
    a_d: np.ndarray | None = None
    source: str = "reference"
    lines: np.ndarray | None = None  # file line of each row (for messages); None: row numbers

    def validate(self) -> None:
        """Shapes, finiteness and increasing time (checked when the table is sampled, so an
        invalid table is refused before any run; the CSV reader names the file's lines)."""
        n = len(self.t)
        for name in ("t", "x_d", "v_d", "a_d"):
            a = getattr(self, name)
            if a is None:
                continue
            a = np.asarray(a, dtype=float)
            if a.ndim != 1 or len(a) != n:
                raise ScenarioError(f"reference {self.source!r}: {name} must be 1-D of length {n}")
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                i = int(bad[0])
                raise ScenarioError(f"reference {self.source!r}: {name} is not finite at sample {i} "
                                    f"({self._row(i)}): {float(a[i])!r}")
        if n < 2:
            raise ScenarioError(f"reference {self.source!r}: needs at least two rows, got {n}")
        t = np.asarray(self.t, dtype=float)
        bad = np.flatnonzero(t[1:] <= t[:-1])
        if bad.size:
            i = int(bad[0]) + 1
            raise ScenarioError(f"reference {self.source!r}: {self._row(i)}: time not strictly "
                                f"increasing (t = {float(t[i])!r} s after t = {float(t[i - 1])!r} s)")

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def _row(self, i: int) -> str:
        if self.lines is not None:
            return f"line {int(self.lines[i])}"
        return f"row {i + 1}"

    def jumps(self) -> np.ndarray:
        """Indices ``i`` of the row gaps ``(t_i, t_{i+1})`` that are jumps (see the class doc)."""
        t = np.asarray(self.t, dtype=float)
        x = np.asarray(self.x_d, dtype=float)
        return np.flatnonzero(np.abs(np.diff(x)) > JUMP_SPEED_M_S * np.diff(t))

    def pieces(self) -> list[tuple[int, int]]:
        """``(first row, last row + 1)`` of each smooth piece between jumps."""
        cuts = [0] + [int(i) + 1 for i in self.jumps()] + [len(self.t)]
        return [(a, b) for a, b in zip(cuts[:-1], cuts[1:])]

    def reference(self, dt: float) -> Reference:
        """The reference on ``t = k dt``, k = 0..round(t_end/dt) (rules in the class doc).

        Raises
        ------
        ScenarioError
            The rows alias on the grid (naming the row), or the grid is invalid.
        """
        from scipy.interpolate import PchipInterpolator

        self.validate()
        n = _sample_count(self.duration, dt, str(self.source))
        tg = np.minimum(np.arange(n + 1) * dt, self.duration)
        t = np.asarray(self.t, dtype=float)
        xr = np.asarray(self.x_d, dtype=float)
        x = np.empty(n + 1); v = np.zeros(n + 1); a = np.zeros(n + 1)
        # the row piece each grid sample reads: the last row at or before it (a sample inside a
        # jump gap holds the value before the jump)
        row = np.clip(np.searchsorted(t, tg + _T_EPS * dt, side="right") - 1, 0, len(t) - 1)
        for lo, hi in self.pieces():
            m = (row >= lo) & (row < hi)
            if not np.any(m):
                continue
            tp, xp = t[lo:hi], xr[lo:hi]
            tq = np.minimum(tg[m], tp[-1])  # grid samples in the gap after the piece: its end
            if hi - lo == 1:
                x[m] = xp[0]
                continue
            f = PchipInterpolator(tp, xp)
            inside = tg[m] <= tp[-1] + _T_EPS * dt
            x[m] = f(tq)
            v[m] = np.where(inside, f(tq, 1), 0.0)
            a[m] = np.where(inside, f(tq, 2), 0.0)
        if self.v_d is not None:
            vr = np.asarray(self.v_d, dtype=float)
            v = np.interp(tg, t, vr)
            if self.a_d is None:
                a = PchipInterpolator(t, vr)(tg, 1)
        if self.a_d is not None:
            a = np.interp(tg, t, np.asarray(self.a_d, dtype=float))
        self._check_alias(tg, x, dt)
        return Reference(float(dt), x, v, a, np.zeros(n + 1, dtype=np.int64), ("reference",),
                         self.source)

    def _check_alias(self, tg: np.ndarray, xg: np.ndarray, dt: float) -> None:
        """Refuse rows whose content the grid cannot hold (plant Nyquist, V29)."""
        t = np.asarray(self.t, dtype=float)
        xr = np.asarray(self.x_d, dtype=float)
        keep = np.ones(len(t), dtype=bool)
        for i in self.jumps():  # a jump is a step, not content to resolve: the rows within one
            keep[(t > t[i] - dt) & (t < t[i + 1] + dt)] = False  # grid step of it are not read back
        dev = np.abs(np.interp(t, tg, xg) - xr)
        dev[~keep] = 0.0
        i = int(np.argmax(dev)) if len(dev) else 0
        if len(dev) and dev[i] > ALIAS_TOL_M:
            raise ScenarioError(
                f"{self.source}: {self._row(i)}: x_d = {float(xr[i])!r} m at t = {float(t[i])!r} s "
                f"varies faster than the plant grid can hold (dt_plant = {dt:g} s, Nyquist "
                f"{0.5 / dt:g} Hz): read back from the grid it is {float(dev[i]):.3g} m off "
                f"(limit {ALIAS_TOL_M:g} m); low-pass filter or resample the reference")


def _cell(c: str, col: str, lineno: int, origin: str) -> float:
    """One CSV cell as a finite float; the message names the line, column and text."""
    c = c.strip()
    try:
        if "_" in c:  # Python's float() reads "1_0" as 10: not a number in a CSV
            raise ValueError(c)
        x = float(c)
    except ValueError:
        raise ScenarioError(f"{origin}: line {lineno}: column {col!r} = {c!r} is not a number") from None
    if not math.isfinite(x):
        raise ScenarioError(f"{origin}: line {lineno}: column {col!r} = {c!r} is not finite")
    return x


def _read_columns(reader, origin: str):
    """Header and one ``array('d')`` per column (8 bytes a value: bounded memory for large
    files), and the file line of each data row."""
    from array import array

    header = None
    cols: list = []
    lines = array("q")
    for lineno, row in enumerate(reader, start=1):
        if not row or all(c.strip() == "" for c in row) or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [c.strip() for c in row]
            cols = [array("d") for _ in header]
            continue
        if len(row) != len(header):
            raise ScenarioError(f"{origin}: line {lineno}: {len(row)} values for {len(header)} "
                                f"columns {header}")
        for j, (col, c) in enumerate(zip(header, row)):
            cols[j].append(_cell(c, col, lineno, origin))
        if cols[0][-1] > MAX_DURATION_S:
            raise ScenarioError(f"{origin}: line {lineno}: column {header[0]!r} = {row[0].strip()!r} s "
                                f"is beyond the longest run allowed, {MAX_DURATION_S:g} s "
                                "(hpea_analysis.sim.limits.MAX_DURATION_S)")
        lines.append(lineno)
    return header, cols, lines


def load_reference_csv(path: str | Path) -> TabulatedReference:
    """Read a reference CSV with a header row ``t, x_d`` (optional ``v_d``, ``a_d``).

    Units: ``t`` [s], ``x_d`` [m], ``v_d`` [m/s], ``a_d`` [m/s^2]. Lines starting with ``#``
    are comments; a UTF-8 byte-order mark is accepted. Time must start at 0, increase
    strictly and stay within :data:`hpea_analysis.sim.limits.MAX_DURATION_S`. The file is read
    row by row into 8-byte columns (memory about 8 bytes a value plus the line numbers, below
    the file's own size for ordinary number widths). How the rows become the plant-grid
    reference is :class:`TabulatedReference`.

    Raises
    ------
    ScenarioError
        Unreadable file, missing or unknown column, no data rows, a non-numeric (``1_0``
        included) or non-finite value, time not starting at 0, not strictly increasing or
        beyond the longest run (naming the line and values).
    """
    path = Path(path)
    origin = str(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            header, cols, lines = _read_columns(csv.reader(fh), origin)
    except OSError as exc:
        raise ScenarioError(f"cannot read reference file {origin!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{origin}: not a UTF-8 text file") from None
    except csv.Error as exc:
        raise ScenarioError(f"{origin}: not a valid CSV file ({exc})") from None
    if header is None:
        raise ScenarioError(f"{origin}: empty file (expected a header row 't,x_d' and data rows)")
    if len(set(header)) != len(header):
        raise ScenarioError(f"{origin}: duplicate column in header {header}")
    for c in header:
        if c not in _CSV_REQUIRED + _CSV_OPTIONAL:
            raise ScenarioError(f"{origin}: unknown column {c!r} (allowed: "
                                f"{list(_CSV_REQUIRED + _CSV_OPTIONAL)})")
    for c in _CSV_REQUIRED:
        if c not in header:
            raise ScenarioError(f"{origin}: missing column {c!r} (header is {header})")
    n_rows = len(lines)
    if n_rows == 0:
        raise ScenarioError(f"{origin}: no data rows (only a header)")
    if n_rows < 2:
        raise ScenarioError(f"{origin}: needs at least two data rows, got {n_rows}")
    col = {c: np.frombuffer(cols[i], dtype=float) for i, c in enumerate(header)}
    line_of = np.frombuffer(lines, dtype=np.int64)
    t = col["t"]
    if t[0] != 0.0:
        raise ScenarioError(f"{origin}: line {line_of[0]}: t = {float(t[0])!r} s; the reference must start at t = 0")
    bad = np.flatnonzero(t[1:] <= t[:-1])
    if bad.size:
        i = int(bad[0])
        raise ScenarioError(f"{origin}: line {line_of[i + 1]}: time not strictly increasing "
                            f"(t = {float(t[i + 1])!r} s after t = {float(t[i])!r} s)")
    return TabulatedReference(t, col["x_d"], col.get("v_d"), col.get("a_d"), origin, line_of)


def reference_csv_text(t, x_d, v_d=None, a_d=None) -> str:
    """CSV text of a tabulated reference (header ``t,x_d[,v_d,a_d]``, full float precision):
    the inverse of :func:`load_reference_csv`."""
    cols = [("t", t), ("x_d", x_d)] + [(n, c) for n, c in (("v_d", v_d), ("a_d", a_d)) if c is not None]
    rows = [",".join(n for n, _ in cols)]
    arrs = [np.asarray(c, dtype=float) for _, c in cols]
    rows += [",".join(repr(float(a[i])) for a in arrs) for i in range(len(arrs[0]))]
    return "\n".join(rows) + "\n"


def scenario_breakpoints(sc: Scenario, rows_per_cycle: int = 16,
                         jump_s: float = 1e-6) -> TabulatedReference:
    """A scenario as sparse breakpoints (positions only): each ``step``/``hold`` by its first
    and last value, each ``sine`` by ``rows_per_cycle`` rows a cycle, a step as two rows
    ``jump_s`` apart (a jump, :data:`JUMP_SPEED_M_S`). Read back by
    :class:`TabulatedReference`, it is the scenario up to the interpolation error of the sines."""
    t, x = [], []
    bnd = sc.boundaries
    level = sc.start
    for i, seg in enumerate(sc.segments):
        t0 = float(bnd[i])
        if seg.kind == "sine":
            n = max(2, int(math.ceil(seg.duration * seg.frequency * rows_per_cycle)))
            tau = np.arange(n) * (seg.duration / n)
        else:
            tau = np.array([0.0, seg.duration - jump_s])
        xs = seg.evaluate(tau, level)[0]
        t += list(t0 + tau); x += list(xs)
        level = seg.end_level(level)
    t.append(float(bnd[-1])); x.append(level)
    return TabulatedReference(np.array(t), np.array(x), source=f"{sc.name} (breakpoints)")


def reference_exports(sc: Scenario, dt: float) -> dict[str, TabulatedReference]:
    """V29's three tabulated forms of a scenario (positions only, the derivatives left to
    :class:`TabulatedReference`): sampled at the plant step ``dt``, at 1 kHz, and as sparse
    breakpoints (:func:`scenario_breakpoints`)."""
    at_dt, at_1k = sc.reference(dt), sc.reference(1e-3)
    return {"plant step": TabulatedReference(at_dt.t, at_dt.x_d, source=f"{sc.name} at dt"),
            "1 kHz": TabulatedReference(at_1k.t, at_1k.x_d, source=f"{sc.name} at 1 kHz"),
            "breakpoints": scenario_breakpoints(sc)}


def check_bandwidth(source, Ts: float, who: str = "controller") -> None:
    """Refuse a reference with content at or above the Nyquist frequency ``1/(2 Ts)`` of a
    loop sampled every ``Ts`` [s] (V29): a scenario's ``sine`` segment (naming it), or a CSV
    whose smooth pieces (between jumps) have a Hann-windowed FFT amplitude above
    :data:`NYQUIST_TOL_M`
    there (naming the rows). The plant grid's own Nyquist is checked when a reference is
    sampled (:meth:`Scenario.reference`, :meth:`TabulatedReference.reference`).

    Raises
    ------
    ScenarioError
    """
    f_n = 0.5 / Ts
    if isinstance(source, Scenario):
        for i, seg in enumerate(source.segments, start=1):
            if seg.kind == "sine" and seg.frequency >= f_n:
                raise ScenarioError(
                    f"scenario {source.name!r}: segment {i} ({seg.name!r}): frequency_hz = "
                    f"{seg.frequency!r} is at or above the {who}'s Nyquist frequency {f_n:g} Hz "
                    f"(T_s = {Ts:g} s): it would alias")
        return
    if not isinstance(source, TabulatedReference):
        return
    from scipy.interpolate import PchipInterpolator

    source.validate()
    dt = Ts / 2.0
    for lo, hi in source.pieces():
        t = np.asarray(source.t[lo:hi], dtype=float)
        if hi - lo < 4 or t[-1] - t[0] < 2 * Ts:
            continue
        tg = np.arange(t[0], t[-1], min(dt, float(np.min(np.diff(t)))))
        if len(tg) > 1 << 22:
            continue  # too long for one FFT: the grid check still holds (documented limit)
        xg = PchipInterpolator(t, np.asarray(source.x_d[lo:hi], dtype=float))(tg)  # as read
        xg = xg - np.linspace(xg[0], xg[-1], len(xg))
        win = np.hanning(len(xg))  # the piece's ends leak into every bin without a window
        amp = 2.0 * np.abs(np.fft.rfft(xg * win)) / np.sum(win)
        f = np.fft.rfftfreq(len(xg), tg[1] - tg[0])
        hiband = f >= f_n
        if np.any(hiband) and float(np.max(amp[hiband])) > NYQUIST_TOL_M:
            k = int(np.flatnonzero(hiband)[np.argmax(amp[hiband])])
            raise ScenarioError(
                f"{source.source}: {source._row(lo)} to {source._row(hi - 1)}: content of "
                f"{float(amp[k]):.3g} m at {float(f[k]):g} Hz, at or above the {who}'s Nyquist "
                f"frequency {f_n:g} Hz (T_s = {Ts:g} s; limit {NYQUIST_TOL_M:g} m): it would alias")


def as_reference(source, dt: float) -> Reference:
    """Sample a :class:`Scenario`, :class:`TabulatedReference` or :class:`Reference` on ``dt``."""
    if isinstance(source, (Scenario, TabulatedReference, Reference)):
        return source.reference(dt)
    raise ScenarioError(f"expected a Scenario, TabulatedReference or Reference, got {type(source).__name__}")
