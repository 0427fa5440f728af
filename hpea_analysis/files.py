"""The one JSON writer of the package: canonical JSON, sorted keys, NaN/inf refused.

It sits at the bottom of the import graph, so the analysis commands (``hpea audit``) and the
report (:func:`hpea_analysis.report.render.dump_json`) write their files through the same code.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from hpea_analysis.params import HPEAInputError

__all__ = ["write_json", "OutputPathError"]


class OutputPathError(HPEAInputError):
    """An output path cannot be written (missing folder, is a folder)."""


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as canonical JSON (indent 2, sorted keys, trailing newline, UTF-8).

    Parameters
    ----------
    path : Path
        File to write.
    obj : Any
        Plain JSON data (dicts, lists, str, int, finite float, bool, None); non-finite floats
        raise ``ValueError`` so a file never holds ``NaN``. The report converts its data with
        ``_jsonable`` first (non-finite floats become strings).
    """
    Path(path).write_text(json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n",
                          encoding="utf-8")
