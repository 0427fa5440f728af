"""The result of one closed-loop run and its per-step columns (CSV).

:class:`ClosedLoopResult` is what :func:`hpea_analysis.sim.loop.simulate` returns: picklable,
arrays in SI. :func:`timeseries_columns` names its per-step columns with their units.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hpea_analysis.files import write_text
from hpea_analysis.params import Params

__all__ = ["ClosedLoopResult", "PlantLoopResult", "timeseries_columns", "write_timeseries_csv"]


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """One closed-loop run (arrays in SI; see the module docstring for what is recorded).

    Per plant step (length N): ``t``, ``x_d``, ``v_d``, ``a_d``, ``segment``, ``x_p``, ``v``,
    ``P_A``, ``P_B``, ``F_p``, ``F_e`` (applied), ``u_v`` (N, 4) (applied), ``F_pd`` (held
    desired pneumatic force; NaN for MPC1).

    Per controller sample (length M): ``t_ctrl``, ``calc_ns`` (wall-clock time of the call),
    ``status``, ``fallback``, ``qp_status``, ``iterations`` (-1 when not reported),
    ``solve_time_us`` (solver-reported, NaN when not reported), ``cmd`` (as returned, NaN rows
    when unusable), ``cmd_applied`` (after the loop's checks), ``loop_action`` ("", "clipped",
    "held"), ``saturated`` (controller-reported saturation of its law), ``qp_bound_violation``.

    Per PI sample: ``pi_calc_ns``.

    ``counters``: solver_failures, fallbacks, controller_fallbacks, loop_holds,
    bound_violations, max_bound_excess, nonfinite_commands, budget_overruns, pi_budget_overruns,
    rate_violations, max_rate_excess, applied_out_of_bounds, n_ctrl_samples, n_pi_samples.
    """

    controller: str
    kind: str
    Ts: float
    Ts_pi: float
    dt_plant: float
    params: Params
    source: str
    labels: tuple
    options: dict
    t: np.ndarray
    x_d: np.ndarray
    v_d: np.ndarray
    a_d: np.ndarray
    segment: np.ndarray
    x_p: np.ndarray
    v: np.ndarray
    P_A: np.ndarray
    P_B: np.ndarray
    F_p: np.ndarray
    F_e: np.ndarray
    u_v: np.ndarray
    F_pd: np.ndarray
    t_ctrl: np.ndarray
    calc_ns: np.ndarray
    status: tuple
    fallback: tuple
    qp_status: tuple
    iterations: np.ndarray
    solve_time_us: np.ndarray
    cmd: np.ndarray
    cmd_applied: np.ndarray
    loop_action: tuple
    saturated: np.ndarray
    qp_bound_violation: np.ndarray
    pi_calc_ns: np.ndarray
    counters: dict
    air_mass_kg: np.ndarray
    completed: bool = True
    abort_reason: str = ""

    @property
    def n_steps(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return self.n_steps * self.dt_plant

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays by name (for golden files and CSV)."""
        return {k: getattr(self, k) for k in ("t", "x_d", "v_d", "a_d", "x_p", "v", "P_A", "P_B",
                                              "F_p", "F_e", "u_v", "F_pd")}

    def to_pandas(self, which: str = "plant") -> "pandas.DataFrame":  # noqa: F821 - imported below
        """The recorded time series as a :class:`pandas.DataFrame`, indexed by time ``t_s`` [s].

        Parameters
        ----------
        which : {"plant", "controller"}
            ``"plant"`` (default): one row per plant step (``n_steps`` rows): ``x_d_m``,
            ``v_d_mps``, ``a_d_mps2``, ``segment`` (index into ``labels``), ``x_p_m``, ``v_mps``,
            ``P_A_Pa``, ``P_B_Pa``, ``F_p_N``, ``F_e_N`` (applied), ``u_v1`` ... ``u_v4``
            (applied valve commands [1]), ``F_pd_N`` (held desired pneumatic force, NaN for
            MPC1). ``"controller"``: one row per controller sample (index ``t_ctrl``):
            ``calc_ns``, ``status``, ``fallback``, ``qp_status``, ``iterations``,
            ``solve_time_us``, the command as returned (``cmd_<component>``) and as applied
            (``applied_<component>``), the components being ``F_pd_N, F_e_N`` for a force
            command and ``u_v1 ... u_v4, F_e_N`` for a valve command, ``loop_action``,
            ``saturated`` and ``qp_bound_violation``. The PI timings (``pi_calc_ns``) and the
            scalars (``counters``, ``air_mass_kg``) stay on the result.
        """
        import pandas as pd

        if which == "plant":
            columns = {"x_d_m": self.x_d, "v_d_mps": self.v_d, "a_d_mps2": self.a_d,
                       "segment": self.segment, "x_p_m": self.x_p, "v_mps": self.v,
                       "P_A_Pa": self.P_A, "P_B_Pa": self.P_B, "F_p_N": self.F_p, "F_e_N": self.F_e,
                       **{f"u_v{i + 1}": self.u_v[:, i] for i in range(self.u_v.shape[1])},
                       "F_pd_N": self.F_pd}
            index = self.t
        elif which == "controller":
            parts = (["F_pd_N", "F_e_N"] if self.kind == "force"
                     else [f"u_v{i + 1}" for i in range(self.cmd.shape[1] - 1)] + ["F_e_N"])
            columns = {"calc_ns": self.calc_ns, "status": list(self.status),
                       "fallback": list(self.fallback), "qp_status": list(self.qp_status),
                       "iterations": self.iterations, "solve_time_us": self.solve_time_us,
                       **{f"cmd_{n}": self.cmd[:, i] for i, n in enumerate(parts)},
                       **{f"applied_{n}": self.cmd_applied[:, i] for i, n in enumerate(parts)},
                       "loop_action": list(self.loop_action), "saturated": self.saturated,
                       "qp_bound_violation": self.qp_bound_violation}
            index = self.t_ctrl
        else:
            raise ValueError(f"which = {which!r}; expected 'plant' or 'controller'")
        return pd.DataFrame(columns, index=pd.Index(index, name="t_s"), copy=True)


@dataclass(frozen=True, eq=False)
class PlantLoopResult:
    """One closed-loop run on a protocol plant (:func:`hpea_analysis.sim.plant_loop.simulate_plant`).

    Per plant step (length N): ``t``, ``x_d``, ``v_d``, ``a_d``, ``X`` (N, states) at ``t``,
    ``U`` (N, inputs) applied over the step. Per controller sample (length M): ``t_ctrl``,
    ``calc_ns``, ``status``, ``fallback``, ``cmd`` (as returned), ``cmd_applied``,
    ``loop_action``. ``counters`` as :class:`ClosedLoopResult`'s (the inner loop is not timed,
    so there is no ``pi_budget_overruns``); ``completed`` is False when the plant's state left
    its domain (``abort_reason`` says when and where).
    """

    controller: str
    kind: str
    Ts: float
    dt: float
    source: str
    plant: str
    state_names: tuple
    input_names: tuple
    options: dict
    t: np.ndarray
    x_d: np.ndarray
    v_d: np.ndarray
    a_d: np.ndarray
    X: np.ndarray
    U: np.ndarray
    t_ctrl: np.ndarray
    calc_ns: np.ndarray
    status: tuple
    fallback: tuple
    cmd: np.ndarray
    cmd_applied: np.ndarray
    loop_action: tuple
    counters: dict
    completed: bool = True
    abort_reason: str = ""

    @property
    def n_steps(self) -> int:
        return len(self.t)

    def state(self, name: str) -> np.ndarray:
        """The recorded state ``name`` (one of ``state_names``)."""
        return self.X[:, self._index(self.state_names, name, "state")]

    def input(self, name: str) -> np.ndarray:
        """The applied input ``name`` (one of ``input_names``)."""
        return self.U[:, self._index(self.input_names, name, "input")]

    @staticmethod
    def _index(names, name, what) -> int:
        try:
            return names.index(name)
        except ValueError:
            raise KeyError(f"no {what} {name!r}; the plant has {list(names)}") from None

    def rmse(self, position: str = "x_p") -> float:
        """Root mean square of ``x_d - position`` over the recorded steps [state units]."""
        return float(np.sqrt(np.mean((self.x_d - self.state(position)) ** 2)))

    def to_pandas(self) -> "pandas.DataFrame":  # noqa: F821 - imported below
        """One row per plant step, indexed by ``t_s``: ``x_d``, ``v_d``, ``a_d``, then every
        state and every applied input under its own name."""
        import pandas as pd

        columns = {"x_d": self.x_d, "v_d": self.v_d, "a_d": self.a_d,
                   **{n: self.X[:, i] for i, n in enumerate(self.state_names)},
                   **{n: self.U[:, i] for i, n in enumerate(self.input_names)}}
        return pd.DataFrame(columns, index=pd.Index(self.t, name="t_s"), copy=True)


def timeseries_columns(r: ClosedLoopResult) -> tuple[list[str], np.ndarray]:
    """Per-step columns with their units (for CSV): names and an (N, 13) array."""
    names = ["t_s", "x_d_m", "x_p_m", "v_mps", "P_A_Pa", "P_B_Pa", "F_p_N", "F_e_N",
             "u_v1", "u_v2", "u_v3", "u_v4", "F_pd_N"]
    data = np.column_stack([r.t, r.x_d, r.x_p, r.v, r.P_A, r.P_B, r.F_p, r.F_e, r.u_v, r.F_pd])
    return names, data


def write_timeseries_csv(r: ClosedLoopResult, path: Path, group=None) -> None:
    """Write the per-step columns (:func:`timeseries_columns`) as CSV, atomically; with
    ``group`` (an :class:`~hpea_analysis.files.AtomicGroup`), as one of its members."""
    names, data = timeseries_columns(r)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in data:
        w.writerow([repr(float(v)) for v in row])
    (write_text if group is None else group.write_text)(path, buf.getvalue())
