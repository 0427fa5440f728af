"""hpea-analysis: analysis and verification of HPEA controllers (Rouzbeh & Bone, Actuators 2020).

The public face: a closed loop from one import::

    import hpea_analysis as hpea

    controller = hpea.build("mpc2", hpea.TABLE1)
    result = hpea.simulate(hpea.Plant(hpea.TABLE1), controller, hpea.paper_scenario())
    print(hpea.summary(result)["rmse_mm"], result.to_pandas().head())

Only the parameter names are imported with the package; every other name is imported on first
use (:pep:`562`), so ``import hpea_analysis`` and ``hpea --version`` load no numerical package.
"""

from hpea_analysis import _numba_cache

_numba_cache.refresh()  # before any kernel is loaded: numba's cache misses changes in called modules

from hpea_analysis.params import TABLE1, HPEAInputError, ParameterError, Params, load_params  # noqa: E402

__version__ = "0.1.0"

#: Public name -> ``"module:attribute"``, imported on first access.
_LAZY = {
    "simulate": "hpea_analysis.sim.loop:simulate",
    "SimOptions": "hpea_analysis.sim.loop:SimOptions",
    "ClosedLoopResult": "hpea_analysis.sim.result:ClosedLoopResult",
    "Plant": "hpea_analysis.model.plant:Plant",
    "PlantModel": "hpea_analysis.model.protocol:PlantModel",
    "build": "hpea_analysis.control.registry:build",
    "linear_mpc": "hpea_analysis.control.mpc:linear_mpc",
    "MPCSignals": "hpea_analysis.control.mpc:MPCSignals",
    "LinearModel": "hpea_analysis.model.linear:LinearModel",
    "PlantLoopResult": "hpea_analysis.sim.result:PlantLoopResult",
    "Scenario": "hpea_analysis.sim.scenarios:Scenario",
    "Segment": "hpea_analysis.sim.scenarios:Segment",
    "load_scenario": "hpea_analysis.sim.scenarios:load_scenario",
    "paper_scenario": "hpea_analysis.sim.scenarios:paper_scenario",
    "summary": "hpea_analysis.analysis.metrics:summary",
    "lower_bound": "hpea_analysis.analysis.limits:lower_bound",
    "achievable": "hpea_analysis.analysis.achievable:achievable",
}

__all__ = ["TABLE1", "HPEAInputError", "ParameterError", "Params", "load_params", "__version__",
           *_LAZY]


def __getattr__(name: str):
    try:
        target = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    import importlib

    module, attr = target.split(":")
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value  # the next access skips this hook
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
