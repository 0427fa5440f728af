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
# # 3. The four controllers in closed loop
#
# MPC1, MPC2, MPC3 (PIQP) and the linear two-loop controller track a reference of steps and
# sines on the nonlinear plant. The paper gives no amplitudes; the default scenario is our
# documented choice. This notebook runs a shortened version and compares the controllers.

# %%
import matplotlib.pyplot as plt
import numpy as np

from hpea_analysis import TABLE1
from hpea_analysis.analysis import metrics as M
from hpea_analysis.analysis.closed_loop import section4_statements
from hpea_analysis.sim.scenarios import paper_scenario
from hpea_analysis.control.registry import CONTROLLER_NAMES
from hpea_analysis.sim.loop import run

p = TABLE1
scenario = paper_scenario().time_scaled(0.4)  # 40 % of the default durations, to keep this quick
print(scenario.description if hasattr(scenario, "description") else scenario)

# %%
runs = {name: run(name, scenario, p) for name in CONTROLLER_NAMES}
summaries = {k: M.summary(r) for k, r in runs.items()}
for k, s in summaries.items():
    print(f"{k:7s} RMSE {s['rmse_mm']:6.2f} mm  mean|F_p| {s['mean_abs_fp_N']:6.2f} N  "
          f"mean|F_e| {s['mean_abs_fe_N']:6.2f} N  failures {s['solver_failures']}  fallbacks {s['fallbacks']}")
    assert s["bound_violations"] == 0

# %% [markdown]
# ## Tracking errors on one axis (as Figure 8)

# %%
fig, ax = plt.subplots(figsize=(7, 3.5))
for k, r in runs.items():
    ax.plot(r.t, (r.x_d - r.x_p) * 1e3, lw=0.8, label=k)
ax.set_xlabel("time [s]")
ax.set_ylabel("tracking error [mm]")
ax.legend()
ax.grid(alpha=0.3)

# %% [markdown]
# ## Ranking and the paper's claims
# The paper ranks MPC3 first. Which ranking does the honest simulation give at this amplitude?

# %%
print("ranking by RMSE:", M.ranking(summaries))
for c in M.claims_table(summaries):
    print(c)
# the paper's qualitative statements about Figures 4-8, decided on these runs
for st in section4_statements(summaries, runs["mpc1"].labels):
    print(f"{st['statement']}: {st['holds']}")

# %% [markdown]
# ## Force allocation of MPC3 (as Figure 6b)
# The pneumatic actuator carries the large, slow force; the motor the fast residual.

# %%
r = runs["mpc3"]
fig, ax = plt.subplots(figsize=(7, 3.2))
ax.plot(r.t, r.F_p, lw=0.8, label="F_p (pneumatic)")
ax.plot(r.t, r.F_e, lw=0.8, label="F_e (motor)")
ax.axhline(p.F_e_max, color="k", ls=":", lw=0.6)
ax.axhline(-p.F_e_max, color="k", ls=":", lw=0.6)
ax.set_xlabel("time [s]")
ax.set_ylabel("force [N]")
ax.legend()
assert np.max(np.abs(r.F_e)) <= p.F_e_max
