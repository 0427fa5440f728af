"""hpea-analysis: analysis and verification of HPEA controllers (Rouzbeh & Bone, Actuators 2020)."""

from hpea_analysis import _numba_cache

_numba_cache.refresh()  # before any kernel is loaded: numba's cache misses changes in called modules

from hpea_analysis.params import TABLE1, HPEAInputError, ParameterError, Params, load_params  # noqa: E402

__version__ = "0.1.0"
__all__ = ["TABLE1", "HPEAInputError", "ParameterError", "Params", "load_params", "__version__"]
