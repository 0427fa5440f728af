"""Shared test configuration: hypothesis profiles (VERIFICATION.md, STYLE.md habit 8).

``HYPOTHESIS_PROFILE=ci`` (default): derandomized, no deadline, >= 500 examples per
property; ``fuzz``: >= 20,000 examples per property (``make fuzz``); ``dev``: quick.
A property that is expensive per example may lower its own count with
``@settings(max_examples=...)`` only under the ``dev`` profile, never under ``ci``.
"""

import os

import matplotlib

matplotlib.use("Agg")

from hypothesis import HealthCheck, settings  # noqa: E402

_common = dict(deadline=None, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
# database=None: a ci run never replays examples saved by an earlier fuzz run on this machine
settings.register_profile("ci", derandomize=True, database=None, max_examples=500, **_common)
settings.register_profile("fuzz", max_examples=20_000, **_common)
settings.register_profile("dev", max_examples=50, **_common)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402


#: Module-scoped fixtures that only patch (no work to share): their modules are not grouped, so
#: the largest property modules, which use them, still spread over every xdist process.
UNGROUPED_MODULE_FIXTURES = frozenset({"cached_pressure_laws"})


def pytest_collection_modifyitems(config, items):
    """Every test that uses a module-scoped fixture runs on one xdist process with the other such
    tests of its module (``xdist_group`` named after the module; ``make test`` distributes by
    ``loadgroup``), so each module fixture (closed loops, reports, trajectory optimisations,
    clusters) is built once per session instead of once per process. Other tests go wherever a
    process is free."""
    for item in items:
        defs = getattr(item, "_fixtureinfo", None)
        if defs is None:
            continue
        if any(fd[-1].scope == "module" and name not in UNGROUPED_MODULE_FIXTURES
               for name, fd in defs.name2fixturedefs.items() if fd):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture(autouse=True)
def _close_figures():
    """Close every matplotlib figure a test left open (a report builds dozens; matplotlib warns
    beyond 20 open figures, and warnings are errors here)."""
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def cluster():
    """A real two-worker Dask ``LocalCluster`` on loopback (one single-threaded process per
    worker, dashboard on a free port), closed after the module. allowed-failures 0: a run lost
    to a killed worker reaches the client, which counts and resubmits it (V27)."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address=":0")
    yield c
    c.close()


@pytest.fixture(scope="module")
def cached_pressure_laws():
    """PressureLaws is an immutable function of the parameters, and the closed loop rebuilds it
    (sympy, ~0.1 s) for every run: reuse one per parameter set so the property tests' hundreds of
    short closed loops fit the CI budget (tests/test_properties_mpc.py,
    tests/test_offset_free_properties.py: ``pytestmark = pytest.mark.usefixtures(...)``)."""
    import functools

    import hpea_analysis.control.pressure as pressure_mod

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pressure_mod, "PressureLaws", functools.lru_cache(maxsize=None)(pressure_mod.PressureLaws))
        yield


@pytest.fixture(scope="session")
def shared_quick_report(tmp_path_factory, worker_id):
    """One ``hpea report --quick`` folder for the whole test session: the report costs minutes,
    and the tests that only read one (strict JSON, the browser, the first of the repeated
    reports) need not each pay it. Under xdist the first worker to ask builds it under a file
    lock in the session's shared temporary folder; the others wait and read it. A failed build is
    recorded there, so every worker's test fails with the command's own stderr. Read-only for the
    tests: copy it before changing anything."""
    import fcntl
    import json
    import subprocess
    import sys
    from pathlib import Path

    base = tmp_path_factory.getbasetemp()
    root = base if worker_id == "master" else base.parent  # xdist: one folder per session
    out, outcome = root / "shared_quick_report", root / "shared_quick_report.json"
    with open(root / "shared_quick_report.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not outcome.is_file():
            out.mkdir()
            proc = subprocess.run([sys.executable, "-m", "hpea_analysis.cli", "report", "--quick",
                                   "--no-progress", "--no-cache", "--out", str(out)],
                                  capture_output=True, text=True, timeout=3600,
                                  env={**os.environ, "MPLBACKEND": "Agg"},
                                  cwd=Path(__file__).resolve().parent.parent)
            outcome.write_text(json.dumps({"returncode": proc.returncode, "stderr": proc.stderr[-3000:]}))
    done = json.loads(outcome.read_text())
    assert done["returncode"] == 0, done["stderr"]
    return out
