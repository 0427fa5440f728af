"""The nonlinear plant (1)-(9) and its linear models: the sympy source, the generated kernels, RK4, the Jacobians."""
