# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 2. The Appendix A audit and the linear analysis
#
# The paper's MPCs use linear models linearized about the fixed operating point (16) and
# discretized with Euler (13). Here we build them from the sympy model, compare them element by
# element with Appendix A as printed, and analyse the loops with python-control.

# %%
import matplotlib.pyplot as plt
import numpy as np

from hpea_analysis import TABLE1
from hpea_analysis.analysis import appendix_a as AA
from hpea_analysis.model import linear as L
from hpea_analysis.analysis.loops import loop_analysis
from hpea_analysis.control.settings import MPC3Settings, model_for

p = TABLE1

# %% [markdown]
# ## The derived models
# Each is a python-control `StateSpace` with `dt = T_s`:

# %%
m1 = model_for("mpc1", p)
m3 = model_for("mpc3", p)
print(m1.sys.A.shape, m1.sys.B.shape, "dt =", m1.sys.dt)
np.set_printoptions(precision=4, linewidth=120)
print("MPC3 A_d =\n", m3.A)
# Euler (13): A_d = I + T_s A_c exactly
assert np.array_equal(m3.A, np.eye(3) + MPC3Settings().Ts * m3.Ac)

# %% [markdown]
# ## Appendix A as printed vs derived
# Every element gets a verdict; the discrepancies:

# %%
res = AA.audit(p)
print(f"{len(res.records)} elements audited, {len(res.discrepancies)} discrepancies")
for r in res.discrepancies:
    print(f"{r.model} {r.matrix}[{r.row},{r.col}] {r.name}: {r.verdict} (rel. diff at (16): {r.rel_diff_at_op:.3g})")

# %% [markdown]
# The linear orifice model of MPC1, $A_v = \lambda_8 z$, against the fit (7) read in mm^2:

# %%
finding = AA.orifice_model_finding(p)
{k: v for k, v in finding.items() if not isinstance(v, (list, dict))}

# %% [markdown]
# ## Loops around (16)
# Poles, margins and bandwidth of every loop, all from python-control, and the verdicts
# V3-V5 as data (the same records the report and `hpea verify` show):

# %%
la = loop_analysis(p, quick=False)
rows = la.records
for rec in rows:
    print(f"{rec.loop:38s} {rec.channel:10s} stable={rec.stable!s:5s} GM={rec.gm_db:7.2f} dB "
          f"PM={rec.pm_deg:7.2f} deg  BW={rec.bandwidth_rad_s:8.2f} rad/s")
assert all(np.isfinite(r.spectral_radius) for r in rows)
for c in la.checks:
    print(c.id, c.what, "->", c.figure, "PASS" if c.passed else "FAIL")

# %%
fig, ax = plt.subplots(figsize=(5, 5))
th = np.linspace(0, 2 * np.pi, 200)
ax.plot(np.cos(th), np.sin(th), "k", lw=0.6)
for rec in rows:
    z = np.array(rec.poles)
    if z.size:
        ax.plot(z.real, z.imag, "x", label=rec.loop[:28])
ax.set_aspect("equal")
ax.set_xlabel("Re")
ax.set_ylabel("Im")
ax.set_title("closed-loop poles (discrete time)")
ax.legend(fontsize=6, loc="lower left")
