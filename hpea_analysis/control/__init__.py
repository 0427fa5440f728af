"""The controllers and what they share: the typed interface, settings, the registry, the pressure loop, MPC1-3, the guarded QP."""
