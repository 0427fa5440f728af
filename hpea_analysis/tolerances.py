"""Named tolerances of the verification matrix (docs/VERIFICATION.md), defined once.

A bottom module (it imports nothing): the verification measurers, the closed loop and the
report's closed-loop section all read these names, so a threshold printed in
VERIFICATION.md is written in exactly one place in code.
"""

from __future__ import annotations

__all__ = ["HESSIAN_COND_MAX", "LAW_TOL", "KKT_TOL", "BOUND_TOL", "RATE_TOL", "SLACK_TOL", "JAC_RTOL"]

#: V1 threshold: largest condition number of an MPC's condensed Hessian. Reason: beyond it the
#: interior-point steps lose the digits the 1e-6 certificates of V6 need (VERIFICATION.md V1,
#: "positive definite, cond < 1e10").
HESSIAN_COND_MAX = 1e10

#: V2 threshold: largest difference between the QP plan and the closed-form law where no bound
#: is active, in fractions of each input's scale. Reason: both are the same minimizer; the QP
#: answer agrees to the solver's accuracy (VERIFICATION.md V2, "max abs diff <= 1e-6 (scaled)").
LAW_TOL = 1e-6

#: V6 threshold: largest scaled KKT residual (primal, dual, gap) of a QP answer, computed by
#: our own certificate. Reason: PIQP's own stopping tolerances are 1e-8 .. 1e-6; an answer
#: whose certificate exceeds 1e-6 of the problem's scale is not the QP's solution
#: (VERIFICATION.md V6, "<= 1e-6 (scaled)").
KKT_TOL = 1e-6

#: V7 threshold: a QP answer beyond an input bound, in fractions of the input's scale.
#: Reason: an interior-point answer approaches an active bound to the solver's accuracy, not
#: exactly (VERIFICATION.md V7, "QP: <= 1e-6 beyond"; the applied input is clipped: never beyond).
BOUND_TOL = 1e-6

#: V8 threshold: an applied input change beyond the Delta-u bounds of (19) [N]. Reason: the
#: QP's rate rows hold to the solver's accuracy (VERIFICATION.md V8, "within Delta-u bounds + 1e-6").
RATE_TOL = 1e-6

#: V9 threshold: slack of the soft state bounds (fraction of the state's range) where the
#: hard-constrained QP is feasible. Reason: an exact penalty makes the slack zero up to the
#: solver's accuracy (VERIFICATION.md V9, "slack <= 1e-6").
SLACK_TOL = 1e-6

#: V11 threshold: relative error of a symbolic Jacobian element against central finite
#: differences with steps 1e-6 of each variable's scale. Reason: the central difference's
#: truncation and rounding errors at that step stay below 1e-5 away from the kinks of (2),
#: (6), (7) (VERIFICATION.md V11, "rel. error <= 1e-5").
JAC_RTOL = 1e-5
