"""Draws shared by the differential tests of the MPC QPs (tests/test_backends.py,
tests/test_sparse_mpc.py): hypothesis states over the envelope and their QP data."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from hpea_analysis.control.base import Observation
from hpea_analysis.params import TABLE1
from hpea_analysis.verification.draws import model_data

#: (x_p [m], v [m/s], P_A and P_B as fractions of [P_atm, P_s], a constant reference [m], u_prev
#: as fractions of each input's range).
states = st.tuples(
    st.floats(-0.15, 0.15),
    st.floats(-0.5, 0.5),
    st.floats(0.0, 1.0), st.floats(0.0, 1.0),
    st.floats(-0.1425, 0.1425),
    st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5),
)


def sample(mp, s, p=TABLE1):
    """``(x, r_stack, u_prev)`` in MPC ``mp``'s model coordinates for a drawn state ``s``."""
    x_p, v, fa, fb, xd, fu = s
    span = p.P_s - p.P_atm
    obs = Observation.from_state(p, (x_p, v, p.P_atm + fa * span, p.P_atm + fb * span),
                                 np.full(mp.horizon + 1, xd))
    lo, hi = np.asarray(mp.settings.u_min, float), np.asarray(mp.settings.u_max, float)
    return model_data(mp, obs, lo + np.asarray(fu[:lo.size]) * (hi - lo))
