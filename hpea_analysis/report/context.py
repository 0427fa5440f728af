"""What the report's section builders share: :class:`ReportContext` (inputs, a cache for
expensive shared results, progress) and :class:`Progress`."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from hpea_analysis.params import TABLE1, Params

__all__ = ["ReportContext", "Progress", "changed_settings"]


class Progress:
    """A progress bar per stage on a terminal (tqdm), plain log lines otherwise (CI)."""

    def __init__(self, enabled: bool | None = None, stream=None):
        self.stream = stream or sys.stderr
        if enabled is None:
            enabled = self.stream.isatty() and not os.environ.get("CI")
        self.enabled = enabled

    def stage(self, name: str, total: int | None = None):
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=name, file=self.stream, disable=not self.enabled,
                    leave=False, dynamic_ncols=True)

    def log(self, msg: str):
        print(msg, file=self.stream, flush=True)


@dataclass
class ReportContext:
    """What builders share: inputs, a cache for expensive shared results, progress."""

    params: Params = TABLE1
    scenario_path: Path | None = None
    params_path: Path | None = None
    progress: Progress = field(default_factory=lambda: Progress(False))
    cache: dict = field(default_factory=dict)
    quick: bool = False
    previous_dir: Path | None = None  # an earlier report in the output folder, for V24
    #: Controller settings of the parameter file that differ from Table 1's ({name: settings});
    #: the Table 2 runs use them, the verification of the paper's design does not.
    settings: Mapping[str, Any] = field(default_factory=dict)
    #: The keys of the sections this report builds (set by
    #: :func:`~hpea_analysis.report.render.build_report`; empty for a builder called alone). A
    #: builder that uses what another section shows asks :meth:`builds` first, then computes it
    #: through :mod:`hpea_analysis.report.runs`: nothing depends on the order sections are built in.
    sections: tuple[str, ...] = ()

    def settings_for(self, name: str):
        """The settings Table 2's run of controller ``name`` uses."""
        from hpea_analysis.control.settings import default_settings_for

        return self.settings.get(name) or default_settings_for(name)

    def builds(self, key: str) -> bool:
        """Whether section ``key`` is part of this report."""
        return key in self.sections

    def get(self, key: str, compute: Callable[[], Any]):
        """Compute ``key`` once per report."""
        if key not in self.cache:
            self.cache[key] = compute()
        return self.cache[key]


def changed_settings(config) -> dict[str, Any]:
    """The controller settings of a parameter file (a
    :class:`~hpea_analysis.control.config.RunConfig`) that differ from their defaults, for
    :attr:`ReportContext.settings`: ``{name: settings}`` over the paper's four controllers (Table
    1's) and our own (:data:`~hpea_analysis.control.settings.OWN_SETTINGS_CLASSES`)."""
    from hpea_analysis.constants import CONTROLLER_NAMES
    from hpea_analysis.control.settings import OWN_SETTINGS_CLASSES, default_settings_for

    def default(n):
        return OWN_SETTINGS_CLASSES[n]() if n in OWN_SETTINGS_CLASSES else default_settings_for(n)

    return {n: s for n, s in config.settings.items()
            if (n in CONTROLLER_NAMES or n in OWN_SETTINGS_CLASSES) and s != default(n)}
