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
    """TOML text of a scenario (inverse of :func:`scenario_from_mapping`)."""
    def val(v):
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        return repr(float(v))

    d = sc.to_mapping()
    lines = [f"name = {val(d['name'])}"]
    if "description" in d:
        lines.append(f"description = {val(d['description'])}")
    lines.append(f"start_m = {val(d['start_m'])}")
    for s in d["segment"]:
        lines += ["", "[[segment]]"] + [f"{k} = {val(v)}" for k, v in s.items()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- CSV

_CSV_REQUIRED = ("t", "x_d")
_CSV_OPTIONAL = ("v_d", "a_d")


@dataclass(frozen=True, eq=False)
class TabulatedReference:
    """A reference given at arbitrary increasing times (a CSV).

    ``v_d`` and ``a_d`` are derived from ``x_d`` by second-order finite differences
    (``numpy.gradient`` on the CSV's own time grid) unless the CSV gives them. A step in the
    CSV therefore produces a velocity spike of about ``jump / dt``; give ``v_d``/``a_d``
    columns, or use a scenario file, when that is not wanted.
    """

    t: np.ndarray
    x_d: np.ndarray
    v_d: np.ndarray | None = None
    a_d: np.ndarray | None = None
    source: str = "reference"

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def derivatives(self):
        """``(v_d, a_d)`` on the table's own grid (given, or finite differences)."""
        t = np.asarray(self.t, dtype=float)
        v = np.gradient(self.x_d, t) if self.v_d is None else np.asarray(self.v_d, float)
        a = np.gradient(v, t) if self.a_d is None else np.asarray(self.a_d, float)
        return v, a

    def reference(self, dt: float) -> Reference:
        """Linear interpolation of x_d, v_d, a_d onto ``t = k dt``, k = 0..round(t_end/dt)."""
        n = _sample_count(self.duration, dt, str(self.source))
        tg = np.minimum(np.arange(n + 1) * dt, self.duration)
        v, a = self.derivatives()
        x = np.interp(tg, self.t, self.x_d)
        return Reference(float(dt), x, np.interp(tg, self.t, v), np.interp(tg, self.t, a),
                         np.zeros(n + 1, dtype=np.int64), ("reference",), self.source)


def _parse_rows(rows: Iterable[list[str]], origin: str):
    header = None
    data: list[list[float]] = []
    line_of: list[int] = []
    for lineno, row in rows:
        if not row or all(c.strip() == "" for c in row) or row[0].lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in row]
        if header is None:
            header = cells
            continue
        if len(cells) != len(header):
            raise ScenarioError(f"{origin}: line {lineno}: {len(cells)} values for {len(header)} "
                                f"columns {header}")
        vals = []
        for col, c in zip(header, cells):
            try:
                x = float(c)
            except ValueError:
                raise ScenarioError(f"{origin}: line {lineno}: column {col!r} = {c!r} is not a number") from None
            if not math.isfinite(x):
                raise ScenarioError(f"{origin}: line {lineno}: column {col!r} = {c!r} is not finite")
            vals.append(x)
        data.append(vals)
        line_of.append(lineno)
    return header, data, line_of


def load_reference_csv(path: str | Path) -> TabulatedReference:
    """Read a reference CSV with a header row ``t, x_d`` (optional ``v_d``, ``a_d``).

    Units: ``t`` [s], ``x_d`` [m], ``v_d`` [m/s], ``a_d`` [m/s^2]. Lines starting with ``#``
    are comments. Time must start at 0 and increase strictly.

    Raises
    ------
    ScenarioError
        Unreadable file, missing or unknown column, no data rows, a non-numeric or non-finite
        value, time not starting at 0 or not strictly increasing (naming the line and values).
    """
    path = Path(path)
    origin = str(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(enumerate(csv.reader(fh), start=1))
    except OSError as exc:
        raise ScenarioError(f"cannot read reference file {origin!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{origin}: not a UTF-8 text file") from None
    except csv.Error as exc:
        raise ScenarioError(f"{origin}: not a valid CSV file ({exc})") from None
    header, data, line_of = _parse_rows(rows, origin)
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
    if len(data) == 0:
        raise ScenarioError(f"{origin}: no data rows (only a header)")
    if len(data) < 2:
        raise ScenarioError(f"{origin}: needs at least two data rows, got {len(data)}")
    arr = np.array(data, dtype=float)
    col = {c: arr[:, i] for i, c in enumerate(header)}
    t = col["t"]
    if t[0] != 0.0:
        raise ScenarioError(f"{origin}: line {line_of[0]}: t = {float(t[0])!r} s; the reference must start at t = 0")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0])
        raise ScenarioError(f"{origin}: line {line_of[i + 1]}: time not strictly increasing "
                            f"(t = {float(t[i + 1])!r} s after t = {float(t[i])!r} s)")
    return TabulatedReference(t, col["x_d"], col.get("v_d"), col.get("a_d"), origin)


def as_reference(source, dt: float) -> Reference:
    """Sample a :class:`Scenario`, :class:`TabulatedReference` or :class:`Reference` on ``dt``."""
    if isinstance(source, (Scenario, TabulatedReference, Reference)):
        return source.reference(dt)
    raise ScenarioError(f"expected a Scenario, TabulatedReference or Reference, got {type(source).__name__}")
