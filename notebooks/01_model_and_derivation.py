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
# # 1. The HPEA model and its derivation
#
# This notebook walks through the plant of Rouzbeh & Bone (2020), eqs. (1)-(9): the payload with
# stick-slip friction, the two pneumatic chambers, the four two-way valves and their orifice fit,
# and how the numeric plant is generated from one sympy model.

# %%
import matplotlib.pyplot as plt
import numpy as np
import sympy as sp

from hpea_analysis import TABLE1
from hpea_analysis.control.settings import MPC3Settings
from hpea_analysis.model import symbolic as S
from hpea_analysis.model.plant import Plant, equilibrium_state
from hpea_analysis.analysis.plant_checks import dimensional_checks, modelling_evidence

p = TABLE1

# %% [markdown]
# ## Parameters
# Table 1 lives in one frozen dataclass; every field knows its unit and source.

# %%
for name in ("m_L", "A_A", "A_B", "P_s", "P_atm", "tau_v", "K_pp"):
    f = p.__dataclass_fields__[name]
    print(f"{name:6s} = {getattr(p, name):<10g} [{f.metadata['unit']}]  ({f.metadata['source']})")

# %% [markdown]
# ## The equations, typed once
# The pressure dynamics (4) and the orifice flow (6) as sympy expressions:

# %%
mA = sp.Symbol("mdot_A")
S.pressure_rate_A(mA)

# %%
Av, Pu, Pd = sp.symbols("A_v P_u P_d", positive=True)
S.mass_flow(Av, Pu, Pd)

# %% [markdown]
# (24) is not assumed: substituting (23) into the derivative of (3) gives it, with
# $\kappa = \Psi K_{p,p}$.

# %%
dFp, kappa_expr = S.derive_force_lag()
dFp, kappa_expr

# %% [markdown]
# ## Operating point (16)
# With $F_p = 0$ and the mean pressure at $P_{mid}$:

# %%
x0 = equilibrium_state(p)
plant = Plant(p)
print(f"P_A,op = {x0[2]:.1f} Pa, P_B,op = {x0[3]:.1f} Pa, F_p = {plant.pneumatic_force(x0):.2e} N")

# %% [markdown]
# ## The orifice fit (7) and its unit
# The paper does not give the unit of (7). Read in mm^2, the valve opens fully at about 5 mm^2,
# after a dead band of about 0.16:

# %%
z = np.linspace(0, 1, 201)
area = sp.lambdify(sp.Symbol("z"), S.orifice_area(sp.Symbol("z")).subs(S.param_subs(p)), "numpy")
fig, ax = plt.subplots(figsize=(5, 3))
ax.plot(z, [area(zz) * 1e6 for zz in z], label="fit (7), mm^2")
ax.plot(z, p.lambda_8 * z * 1e6, "--", label="lambda_8 z (MPC1), mm^2")
ax.set_xlabel("normalized spool displacement z")
ax.set_ylabel("orifice area [mm^2]")
ax.legend()
ax.grid(alpha=0.3)

# %%
ev = modelling_evidence(p)
print(f"kappa implied by the fit in mm^2: {ev['kappa_equiv_mm2_1_s']:.0f} 1/s; "
      f"with lambda_8 literally: {ev['kappa_equiv_lambda8_m2_1_s']:.0f} 1/s; paper: {MPC3Settings().kappa:g} 1/s")

# %% [markdown]
# ## An open-loop response
# Charge chamber A and vent chamber B for 0.3 s, then close every valve: the load accelerates,
# and stick-slip friction brings it to rest.

# %%
U = np.zeros((600, 5))
U[:300, 0] = 0.6
U[:300, 3] = 0.6
X = plant.run(x0, U)
t = np.arange(len(X)) * p.dt_plant
fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6, 4))
a1.plot(t, X[:, 0] * 1e3)
a1.set_ylabel("x_p [mm]")
a2.plot(t, X[:, 2] / 1e3, label="P_A")
a2.plot(t, X[:, 3] / 1e3, label="P_B")
a2.set_ylabel("pressure [kPa]")
a2.set_xlabel("time [s]")
a2.legend()
assert np.all(np.isfinite(X))
print(f"final position {X[-1, 0] * 1e3:.1f} mm, final velocity {X[-1, 1]:.3g} m/s")

# %% [markdown]
# ## Table 1, checked against the equations

# %%
for d in dimensional_checks(p):
    if not d.consistent:
        print(f"{d.item}: {d.note}")
