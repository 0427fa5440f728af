"""Where a report comes from: the code's ``git describe`` and the installed package versions
(recorded in ``manifest.json`` and compared by the reproducibility check V24)."""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path

__all__ = ["git_describe", "package_versions", "PACKAGES"]

#: Distributions whose versions a report records.
PACKAGES = ("hpea-analysis", "numpy", "scipy", "sympy", "control", "piqp", "matplotlib", "numba", "tqdm",
            "hypothesis", "pytest", "osqp", "cvxpy")


def git_describe() -> str:
    """``git describe --always --dirty --tags`` of the package's checkout, ``"unknown"`` without git."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], capture_output=True,
                             text=True, cwd=Path(__file__).resolve().parent, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def package_versions() -> dict:
    """Installed version of each of :data:`PACKAGES` (``"not installed"`` when absent)."""
    out = {}
    for n in PACKAGES:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = "not installed"
    return out
