"""The report's shared closed-loop runs: the report's scenario and the four paper-scenario runs,
computed once per report and cached in the :class:`~hpea_analysis.report.context.ReportContext`.

They take a report context, so they live in the report (the loop knows nothing of reports).
"""

from __future__ import annotations

from hpea_analysis.control.registry import CONTROLLER_NAMES
from hpea_analysis.control.warmup import warm_up
from hpea_analysis.sim.loop import ClosedLoopResult, SimOptions, run
from hpea_analysis.sim.scenarios import Scenario, load_scenario, paper_scenario

__all__ = ["QUICK_TIME_SCALE", "report_scenario", "closed_loop_runs"]

#: A quick report (``ctx.quick``) runs the scenario with every duration multiplied by this.
QUICK_TIME_SCALE = 0.5


def report_scenario(ctx) -> Scenario:
    """The scenario of a report: ``ctx.scenario_path`` or the paper-like default, with every
    duration halved when ``ctx.quick``."""
    if getattr(ctx, "scenario_path", None):
        sc = load_scenario(ctx.scenario_path)
    else:
        sc = paper_scenario()
    return sc.time_scaled(QUICK_TIME_SCALE) if getattr(ctx, "quick", False) else sc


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
