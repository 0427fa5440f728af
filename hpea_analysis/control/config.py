"""A parameter file read: the plant's :class:`~hpea_analysis.params.Params` and every
controller's settings table (:mod:`hpea_analysis.control.settings`), for every controller the
registry knows (ours and installed ones too).

It sits above the registry so that the settings know no controller and the registry no file.
The former flat names (``Q_mpc1``, ``N_p``, ``Ts_linear``, ``kappa``, ...) are rejected with a
one-line message naming the new place (:data:`hpea_analysis.params.MOVED`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from hpea_analysis.control.registry import settings_classes
from hpea_analysis.control.settings import SETTINGS_CLASSES, settings_from_mapping
from hpea_analysis.params import TABLE1, ParameterError, Params, params_from_mapping, read_toml

__all__ = ["RunConfig", "load_config", "config_from_mapping"]


@dataclass(frozen=True)
class RunConfig:
    """A parameter file read: the plant's :class:`Params` and each controller's settings."""

    params: Params
    settings: Mapping[str, Any]

    def settings_for(self, name: str):
        """The settings of controller ``name`` (its class's defaults when the file has no table)."""
        return self.settings[name]


def config_from_mapping(data: Mapping[str, Any], base: Params = TABLE1, origin: str = "",
                        classes: Mapping[str, type] | None = None) -> RunConfig:
    """Split a TOML document into the plant part and the controller tables, validate both."""
    classes = dict(SETTINGS_CLASSES if classes is None else classes)
    plant = {k: v for k, v in data.items() if k not in classes}
    params = params_from_mapping(plant, base, origin)
    settings = {}
    for name, cls in classes.items():
        table = data.get(name, {})
        if not isinstance(table, Mapping):
            raise ParameterError(f"{name} = {table!r}: expected a table [{name}] of settings"
                                 + (f" in {origin}" if origin else ""))
        s = settings_from_mapping(cls, table, origin=origin)
        if hasattr(s, "check_against"):
            s.check_against(params)
        settings[name] = s
    return RunConfig(params, settings)


def load_config(path: str | Path | None = None, base: Params = TABLE1) -> RunConfig:
    """Read a parameter file: plant fields and the ``[mpc1]``, ``[mpc2]``, ``[mpc3]``,
    ``[linear]`` tables (and those of registered controllers with a settings class).

    Raises
    ------
    ParameterError
        Unreadable file, bad TOML, unknown key, a former flat name, wrong type, or a value out
        of range; one line naming the table, the field and the value.
    """
    data = {} if path is None else read_toml(path, ParameterError, "parameter file")
    return config_from_mapping(data, base, "" if path is None else str(path), settings_classes())
