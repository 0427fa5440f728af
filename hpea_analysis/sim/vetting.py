"""The closed loop's vetting of every command, shared by the loops of :mod:`hpea_analysis.sim`.

One place for what a loop checks and counts at a controller sample (finite, the right shape
and kind, within the bounds of the command space, its change against the rate bounds) and
for the counter names every loop reports, so the HPEA loop and the loop of any protocol plant
count the same things the same way.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from hpea_analysis.control.base import FALLBACK_NONE, CommandInfo
from hpea_analysis.model.plant import copy_into
from hpea_analysis.params import ParameterError
from hpea_analysis.tolerances import RATE_TOL

#: Fallback name used when the loop itself holds the previous command (unusable command).
LOOP_HOLD = "loop_hold"
#: Controller statuses that are not solver failures.
OK_STATUS = ("solved", "n/a")
#: The figures of a command that reports none.
NO_INFO = CommandInfo()


def steps_of(period: float, dt: float, what: str) -> int:
    """Plant steps in one ``period``; a period that is not a whole multiple of ``dt`` is refused."""
    r = period / dt
    n = int(round(r))
    if n < 1 or abs(r - n) > 1e-9:
        raise ParameterError(f"{what} = {period!r} s must be a whole multiple of dt_plant = {dt!r} s")
    return n


#: Counter names; inside compiled code the counters are a float vector indexed by :data:`C`.
COUNTER_NAMES = ("solver_failures", "fallbacks", "controller_fallbacks", "loop_holds",
                  "bound_violations", "max_bound_excess", "nonfinite_commands", "budget_overruns",
                  "pi_budget_overruns", "rate_violations", "max_rate_excess",
                  "applied_out_of_bounds", "n_ctrl_samples", "n_pi_samples")
C = {n: i for i, n in enumerate(COUNTER_NAMES)}
C_FB, C_HOLDS, C_BV, C_MBE, C_NONFIN, C_BUDGET = (C["fallbacks"], C["loop_holds"],
                                                        C["bound_violations"], C["max_bound_excess"],
                                                        C["nonfinite_commands"], C["budget_overruns"])
C_PIBUDGET, C_RATE, C_MRE, C_AOOB = (C["pi_budget_overruns"], C["rate_violations"],
                                         C["max_rate_excess"], C["applied_out_of_bounds"])
FLOAT_COUNTERS = ("max_bound_excess", "max_rate_excess")
# loop actions, as codes inside the compiled code
ACTIONS = ("", "clipped", "held")
ACT_NONE, ACT_CLIPPED, ACT_HELD = 0, 1, 2

@numba.njit(cache=True, nogil=True)
def excess(u, ref, of_change, lower, upper):  # pragma: no cover
    """Largest excess of ``u`` (with ``of_change``: of ``u - ref``) beyond ``[lower, upper]``
    (0 when within; NaN entries give 0, so check finiteness first)."""
    e = 0.0
    for i in range(u.shape[0]):
        d = u[i] - ref[i] if of_change else u[i]
        e = max(e, d - upper[i], lower[i] - d)
    return e


@numba.njit(cache=True, nogil=True)
def all_finite(u):  # pragma: no cover
    for i in range(u.shape[0]):
        if not math.isfinite(u[i]):
            return False
    return True


@numba.njit(cache=True, nogil=True)
def vet_numeric(u, lower, upper, held, has_rate, rate_lower, rate_upper, prev, applied, cnt
                 ):  # pragma: no cover
    """The numeric vetting of one command of the right shape and kind: finite, within bounds
    (else counted and projected onto them), its change against the rate bounds (counted).

    Writes the command to apply into ``applied`` (``held`` when not finite) and returns the
    loop's action code (``ACT_*``)."""
    if not all_finite(u):
        cnt[C_NONFIN] += 1
        copy_into(applied, held)
        action = ACT_HELD
    else:
        e = excess(u, u, False, lower, upper)
        if e > 0.0:
            cnt[C_BV] += 1
            cnt[C_MBE] = max(cnt[C_MBE], e)
            for i in range(u.shape[0]):
                applied[i] = min(max(u[i], lower[i]), upper[i])
            action = ACT_CLIPPED
        else:
            copy_into(applied, u)
            action = ACT_NONE
    if has_rate:
        ex = excess(applied, prev, True, rate_lower, rate_upper)
        cnt[C_MRE] = max(cnt[C_MRE], ex)
        if ex > RATE_TOL:
            cnt[C_RATE] += 1
    return action


def usable(cmd, kind, m):
    """``(u, raw)``: the command's ``u`` as a float vector of shape (m,), NaN when it is
    unusable (wrong kind or shape: the vetting then holds the previous command and counts a
    non-finite command), and what is recorded as returned (None when not of shape (m,))."""
    u = getattr(cmd, "u", None)
    try:
        u = np.asarray(u, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return np.full(m, np.nan), None
    if u.shape != (m,):
        return np.full(m, np.nan), None
    if getattr(cmd, "kind", kind) != kind:
        return np.full(m, np.nan), u
    return np.ascontiguousarray(u), u


def vet_command(cmd, kind, lower, upper, held, has_rate, rate_lower, rate_upper, prev, applied, cnt):
    """Vet one controller command at its sample and count what it shows.

    The numeric checks of :func:`vet_numeric` (the command to apply goes into ``applied``), then
    the command's status (a solver failure unless :data:`OK_STATUS`) and fallback (the
    controller's own, or :data:`LOOP_HOLD` when the loop held the previous command).
    Returns ``(raw, action, status, fallback)``, ``raw`` the command as returned (None when
    not of the command's shape).
    """
    u, raw = usable(cmd, kind, lower.shape[0])
    action = vet_numeric(u, lower, upper, held, has_rate, rate_lower, rate_upper, prev, applied, cnt)
    status = str(getattr(cmd, "status", "missing"))
    fb = str(getattr(cmd, "fallback", FALLBACK_NONE) or "")
    if action == ACT_HELD:
        fb = fb or LOOP_HOLD
        cnt[C_HOLDS] += 1
    if status not in OK_STATUS:
        cnt[C["solver_failures"]] += 1
    if getattr(cmd, "fallback", FALLBACK_NONE):
        cnt[C["controller_fallbacks"]] += 1
    if fb:
        cnt[C_FB] += 1
    return raw, action, status, fb
