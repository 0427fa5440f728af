"""Whether an MPC's prediction model is usable at its period, checked before anything runs.

Forward Euler (13) maps a stable continuous mode ``lambda`` of (12) to ``1 + T_s lambda``, which
leaves the unit circle once ``T_s > -2 Re(lambda) / |lambda|^2``: the condensed predictions then
grow as ``|1 + T_s lambda|^N_p`` and the QP fails with a Hessian message that blames the weights.
This check names the period instead, for ``hpea simulate``, a study and a tuning.
"""

from __future__ import annotations

import numpy as np

from hpea_analysis.params import ParameterError, Params

__all__ = ["check_prediction_model", "check_settings_model"]

#: Spectral radius above which a discrete mode counts as unstable (the integrator of the
#: position sits at exactly 1).
RADIUS_TOL = 1e-9


def check_prediction_model(name: str, model) -> None:
    """Raise :class:`ParameterError` when Euler (13) makes a stable mode of ``model`` unstable.

    ``model`` is a :class:`~hpea_analysis.model.linear.LinearModel` (``A`` discrete, ``Ac``
    continuous, ``Ts``). A model unstable in continuous time already passes: its growth is not
    a matter of the period.
    """
    A = np.asarray(model.A, float)
    if not np.all(np.isfinite(A)) or max(abs(np.linalg.eigvals(A))) <= 1.0 + RADIUS_TOL:
        return
    lam = np.linalg.eigvals(np.asarray(model.Ac, float))
    stable = lam[lam.real < 0.0]
    if lam.real.max() > 1e-12 or not stable.size:
        return
    lim = -2.0 * stable.real / np.abs(stable) ** 2  # |1 + T_s lambda| < 1  <=>  T_s < lim
    i = int(np.argmin(lim))
    z, Ts = stable[i], float(model.Ts)
    mode = f"{z.real:.3g}" if abs(z.imag) < 1e-12 else f"{z.real:.3g}{z.imag:+.3g}j"
    raise ParameterError(
        f"[{name}] Ts = {Ts!r} s is too long for the Euler prediction model (13): its mode at "
        f"{mode} 1/s is unstable once discretised (|1 + Ts lambda| = {abs(1.0 + Ts * z):.3g} "
        f"> 1); choose Ts < {lim[i]:.3g} s")


def check_settings_model(settings, params: Params) -> None:
    """:func:`check_prediction_model` on the prediction model ``settings`` define for
    ``params`` (MPC1-3 and the offset-free MPC, which uses MPC3's); nothing for a controller
    without one. Costs the model's construction (seconds for MPC1's linearisation, cached)."""
    from hpea_analysis.control.settings import OFMPCSettings, model_for

    if not hasattr(settings, "model_args"):
        return
    name = "mpc3" if isinstance(settings, OFMPCSettings) else settings.table
    check_prediction_model(settings.table, model_for(name, params, settings))
