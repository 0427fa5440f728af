"""The three MPC QPs as built: sizes, Hessian spectra, tolerances, the design choices each MPC
reports, and the measurement behind MPC1's slack penalty (data for the report's MPC design
section; no verdict of its own)."""

from __future__ import annotations

from dataclasses import dataclass

from hpea_analysis.control.mpc import MPC_NAMES, build_mpc, slack_penalty_evidence
from hpea_analysis.params import TABLE1, Params

__all__ = ["MPCDesign", "mpc_design", "SLACK_SAMPLES", "SLACK_SAMPLES_QUICK"]

#: Random samples of the slack-penalty measurement (full, quick).
SLACK_SAMPLES = 300
SLACK_SAMPLES_QUICK = 60


@dataclass(frozen=True)
class MPCDesign:
    """The QPs as built.

    Attributes
    ----------
    mpcs : dict[str, MPC]
        Each MPC built at the parameters (:func:`hpea_analysis.control.mpc.build_mpc`).
    qps : dict[str, dict]
        Per MPC: ``n_variables``, ``n_slacks``, ``n_rows``, ``hessian_cond`` [-],
        ``hessian_eig_min``, ``hessian_eig_max``, ``eps_abs``, ``eps_rel``, ``settings``.
    slack_penalty_evidence : dict
        :func:`hpea_analysis.control.mpc.slack_penalty_evidence`.
    design_choices : list[tuple[str, dict]]
        ``(mpc name, choice)`` for every :meth:`MPC.design_choices` entry.
    """

    mpcs: dict
    qps: dict
    slack_penalty_evidence: dict
    design_choices: list


def mpc_design(p: Params = TABLE1, quick: bool = True) -> MPCDesign:
    """Build the three MPCs and describe their QPs (``quick``: fewer slack-penalty samples)."""
    mpcs = {n: build_mpc(n, p) for n in MPC_NAMES}
    qps = {}
    for n, m in mpcs.items():
        s, q = m.settings, m.qp
        ev = m.hessian_eigenvalues
        qps[n] = {"n_variables": q.n, "n_slacks": q.n_s, "n_rows": q.m,
                  "hessian_cond": m.hessian_condition, "hessian_eig_min": float(ev[0]),
                  "hessian_eig_max": float(ev[-1]), "eps_abs": s.solver.eps_abs,
                  "eps_rel": s.solver.eps_rel, "settings": s.to_json()}
    ev_pen = slack_penalty_evidence(p, n_samples=SLACK_SAMPLES_QUICK if quick else SLACK_SAMPLES)
    choices = [(n, c) for n, m in mpcs.items() for c in m.design_choices()]
    return MPCDesign(mpcs=mpcs, qps=qps, slack_penalty_evidence=ev_pen, design_choices=choices)
