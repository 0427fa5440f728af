"""The report's shared closed-loop runs: the report's scenario (the identified, admissible paper
trajectory unless ``--scenario`` names another), the four controllers' runs on it, the run of our
own controller (the offset-free MPC, apart from the paper's four) and the runs of the named
sensitivity case (the mild ``paper.toml`` trajectory), each computed once per report and cached in
the :class:`~hpea_analysis.report.context.ReportContext`; a run two parts of the report need on
the same scenario and settings is made once and shared.

They take a report context, so they live in the report (the loop knows nothing of reports).
"""

from __future__ import annotations

from hpea_analysis.control.offset_free import NAME as OFMPC
from hpea_analysis.control.registry import CONTROLLER_NAMES, OWN_CONTROLLERS
from hpea_analysis.control.settings import OWN_SETTINGS_CLASSES
from hpea_analysis.control.warmup import warm_up
from hpea_analysis.sim.loop import ClosedLoopResult, SimOptions, run
from hpea_analysis.sim.scenarios import Scenario, Segment, load_scenario, paper_scenario

__all__ = ["QUICK_TIME_SCALE", "OFMPC", "LIMIT_STEP_M", "LIMIT_HOLD_S", "LIMIT_TAIL_S", "limit_step_scenario",
           "identified_scenario", "report_scenario", "closed_loop_runs", "closed_loop_summaries",
           "own_settings", "own_runs",
           "own_limit_runs", "sensitivity_scenario", "sensitivity_runs"]

#: A quick report (``ctx.quick``) runs the scenario with every duration multiplied by this.
QUICK_TIME_SCALE = 0.5
#: The step of our controller's static-friction limit run [m], held for :data:`LIMIT_HOLD_S`
#: [s] after a 0.1 s rest; the error is read over the last :data:`LIMIT_TAIL_S` [s] (longer than
#: the measured hunting period, ~1.5 s: hpea_analysis.control.offset_free's docstring and
#: tests/test_offset_free.py::test_static_friction_offset_is_reduced use the same run).
LIMIT_STEP_M = 0.02
LIMIT_HOLD_S = 4.0
LIMIT_TAIL_S = 2.0


def _quick(ctx, sc: Scenario) -> Scenario:
    return sc.time_scaled(QUICK_TIME_SCALE) if getattr(ctx, "quick", False) else sc


def report_scenario(ctx) -> Scenario:
    """The scenario of a report's Table 2 and figures: ``ctx.scenario_path``, else the identified
    (admissible) paper trajectory (:func:`identified_scenario`), with every duration halved when
    ``ctx.quick``."""
    if getattr(ctx, "scenario_path", None):
        sc = load_scenario(ctx.scenario_path)
    else:
        sc = identified_scenario()
    return _quick(ctx, sc)


def sensitivity_scenario(ctx) -> Scenario:
    """The named sensitivity case: the mild paper-like trajectory (``scenarios/paper.toml``, the
    same as :func:`~hpea_analysis.sim.scenarios.paper_scenario`), durations halved when
    ``ctx.quick``."""
    return _quick(ctx, paper_scenario())


def closed_loop_runs(ctx) -> dict[str, ClosedLoopResult]:
    """The four controllers on the report's scenario (:func:`report_scenario`: ``--scenario`` or
    the paper-like default, durations halved in quick mode), computed once per report and
    cached in ``ctx`` under ``"closed_loop_runs"``.

    Run one after another in this process, so each calculation-time measurement has the
    machine to itself."""
    def compute():
        source = report_scenario(ctx)
        out = {}
        bar = ctx.progress.stage("closed loop: four controllers", total=len(CONTROLLER_NAMES))
        with bar:
            for name in CONTROLLER_NAMES:
                # throw-away objects: no compilation in the timed run; kept for the Table 2 text
                settings = ctx.settings_for(name)  # the parameter file's table, else Table 1's
                ctx.cache.setdefault("warm_ups", {})[name] = warm_up(name, ctx.params, settings)
                out[name] = run(name, source, ctx.params, SimOptions(), settings)
                bar.update(1)
        return out

    return ctx.get("closed_loop_runs", compute)


def closed_loop_summaries(ctx) -> dict[str, dict]:
    """Table 2's record of each of :func:`closed_loop_runs`
    (:func:`hpea_analysis.analysis.metrics.summary`), computed once per report."""
    from hpea_analysis.analysis.metrics import summary

    return ctx.get("closed_loop_summaries", lambda: {n: summary(r) for n, r in closed_loop_runs(ctx).items()})


def own_settings(ctx, name: str = OFMPC):
    """The settings of our controller ``name`` in the report's run: the context's (a parameter
    file's table, when the context carries one) else its defaults (MPC3's Table 1 tuning and the
    filter's noise figures, :class:`~hpea_analysis.control.settings.OFMPCSettings`)."""
    return getattr(ctx, "settings", {}).get(name) or OWN_SETTINGS_CLASSES[name]()


def own_runs(ctx) -> dict[str, ClosedLoopResult]:
    """Our own controllers (:data:`~hpea_analysis.control.registry.OWN_CONTROLLERS`: the
    offset-free MPC) on the report's scenario, computed once per report and cached in ``ctx``
    under ``"own_runs"``, apart from :func:`closed_loop_runs` (the paper's four), so nothing
    that ranks or judges the paper's controllers sees them.

    As for the paper's four: warmed up first on throw-away objects
    (:func:`~hpea_analysis.control.warmup.warm_up`, recorded in ``ctx.cache["own_warm_ups"]``),
    then run in this process after the four, one at a time."""
    def compute():
        closed_loop_runs(ctx)  # the paper's four first: their timings keep the machine to themselves
        source = report_scenario(ctx)
        out = {}
        bar = ctx.progress.stage("closed loop: our controller", total=len(OWN_CONTROLLERS))
        with bar:
            for name in OWN_CONTROLLERS:
                settings = own_settings(ctx, name)
                ctx.cache.setdefault("own_warm_ups", {})[name] = warm_up(name, ctx.params, settings)
                out[name] = run(name, source, ctx.params, SimOptions(), settings)
                bar.update(1)
        return out

    return ctx.get("own_runs", compute)


def limit_step_scenario() -> Scenario:
    """0.1 s at rest, then a :data:`LIMIT_STEP_M` step held :data:`LIMIT_HOLD_S` s: where the
    static friction of the plant (Table 1: F_sf = 18 N) decides what an MPC can settle to."""
    return Scenario((Segment("hold", 0.1), Segment("step", LIMIT_HOLD_S, to=LIMIT_STEP_M)),
                    name=f"step {LIMIT_STEP_M * 1e3:g} mm held {LIMIT_HOLD_S:g} s",
                    description=f"0.1 s at rest, a {LIMIT_STEP_M * 1e3:g} mm step held {LIMIT_HOLD_S:g} s")


def identified_scenario() -> Scenario:
    """The identified paper trajectory shipped with the package
    (``hpea_analysis/data/scenarios/paper_identified.toml``, the same file as
    ``scenarios/paper_identified.toml``)."""
    from importlib import resources

    return load_scenario(resources.files("hpea_analysis") / "data" / "scenarios" / "paper_identified.toml")


def own_limit_runs(ctx) -> dict[str, dict[str, ClosedLoopResult]]:
    """Where our controller's limits show, measured in the report (not typed): MPC3 and the
    offset-free MPC on :func:`limit_step_scenario` (``"step"``) and on
    :func:`identified_scenario` (``"identified"``), the report's plant, each controller's report
    settings; full length in a quick report too (about 19 s of simulated time per controller). A
    scenario equal to the report's (the identified one, in a full report without ``--scenario``)
    takes Table 2's runs of the two. Cached in ``ctx`` under ``"own_limit_runs"``: ``{scenario key:
    {controller: result}}``."""
    def compute():
        ours = own_runs(ctx)  # after the timed runs of Table 2
        out: dict[str, dict[str, ClosedLoopResult]] = {}
        scenarios = {"step": limit_step_scenario(), "identified": identified_scenario()}
        # the same scenario and settings as Table 2's runs (a full report on the default scenario):
        # those runs, not a second copy of each
        shared = {"mpc3": closed_loop_runs(ctx)["mpc3"], OFMPC: ours[OFMPC]}
        bar = ctx.progress.stage("closed loop: our controller's limits", total=2 * len(scenarios))
        with bar:
            for key, sc in scenarios.items():
                out[key] = {}
                for name, settings in (("mpc3", ctx.settings_for("mpc3")), (OFMPC, own_settings(ctx))):
                    same = sc == report_scenario(ctx)
                    out[key][name] = shared[name] if same else run(name, sc, ctx.params, SimOptions(), settings)
                    bar.update(1)
        return out

    return ctx.get("own_limit_runs", compute)


def sensitivity_runs(ctx) -> dict[str, ClosedLoopResult]:
    """The four controllers and ours on :func:`sensitivity_scenario` (the mild ``paper.toml``
    trajectory), each with its report settings, after the Table 2 runs; cached in ``ctx`` under
    ``"sensitivity_runs"``. When the report's scenario is the same (``--scenario
    scenarios/paper.toml``) these are Table 2's runs, not a second copy."""
    def compute():
        paper, ours = closed_loop_runs(ctx), own_runs(ctx)  # the timed runs first
        sc = sensitivity_scenario(ctx)
        if sc == report_scenario(ctx):
            return {**paper, **ours}
        names = (*CONTROLLER_NAMES, *OWN_CONTROLLERS)
        out = {}
        bar = ctx.progress.stage("closed loop: the paper.toml sensitivity case", total=len(names))
        with bar:
            for name in names:
                settings = own_settings(ctx, name) if name in OWN_CONTROLLERS else ctx.settings_for(name)
                out[name] = run(name, sc, ctx.params, SimOptions(), settings)
                bar.update(1)
        return out

    return ctx.get("sensitivity_runs", compute)
