"""``hpea verify``: run the quick checks, print the table, write ``verification.json``."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from hpea_analysis.formatting import jsonable
from hpea_analysis.control.settings import load_config
from hpea_analysis.params import Params
from hpea_analysis.verification.measurers import quick_checks
from hpea_analysis.verification.registry import REGISTRY
from hpea_analysis.verification.verdicts import Row, records

__all__ = ["verify_document", "cli_verify"]


def _verify_out(path) -> Path | None:
    """Where ``hpea verify --out`` writes: a ``.json`` file path (its folder must exist), or a
    folder (existing, or to be created in an existing parent) that receives ``verification.json``."""
    from hpea_analysis.files import OutputPathError

    if path is None:
        return None
    path = Path(path)
    if path.is_dir():
        return path / "verification.json"
    if path.suffix == ".json":
        if not path.parent.is_dir():
            raise OutputPathError(f"--out {str(path)!r}: folder {str(path.parent)!r} does not exist")
        return path
    if path.exists():
        raise OutputPathError(f"--out {str(path)!r} is a file without the .json suffix")
    if not path.parent.is_dir():
        raise OutputPathError(f"--out {str(path)!r}: folder {str(path.parent)!r} does not exist")
    return path / "verification.json"


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=False, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".verification-", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def verify_document(rows: list[Row], p: Params) -> dict[str, Any]:
    """The JSON written by ``hpea verify --out``: the quick rows' records, and every other row
    listed as not run by ``hpea verify`` (``passed`` null)."""
    from hpea_analysis.params import params_hash

    recs = {r["id"]: r for r in records(rows)}
    for r in recs.values():
        r["run_by_verify"] = True
    for s in REGISTRY:
        if s.id not in recs:
            recs[s.id] = {"id": s.id, "what": s.check, "passed": None, "measured": False,
                          "figure": "not run by hpea verify (a report check)", "threshold": s.threshold,
                          "own_threshold": s.own_threshold, "test": list(s.tests), "source": "report",
                          "run_by_verify": False}
    ordered = [recs[s.id] for s in REGISTRY]
    run = [r for r in ordered if r["run_by_verify"]]
    return {"records": ordered, "params_hash": params_hash(p),
            "summary": {"run": len(run), "passed": sum(bool(r["passed"]) for r in run),
                        "failed": [r["id"] for r in run if not r["passed"]],
                        "not_run": [r["id"] for r in ordered if not r["run_by_verify"]]}}


def cli_verify(args) -> int:
    """``hpea verify [--params FILE] [--out PATH]``: run the quick checks, print the table,
    write ``verification.json``; exit 0 when every quick check passes, 1 otherwise.

    Bad parameters or an unusable ``--out`` raise :class:`HPEAInputError` (exit 2) before any
    check runs; the JSON is written atomically after all checks, so no partial file remains.
    """
    p = load_config(getattr(args, "params", None)).params
    out = _verify_out(getattr(args, "out", None))
    rows, wall = quick_checks(p)
    width = max(len(r.figure_text()) for r in rows)
    width = min(width, 48)
    print(f"{'id':<4} {'result':<6} {'figure':<{width}} threshold")
    for r in rows:
        fig = r.figure_text()
        fig = fig if len(fig) <= width else fig[:width - 3] + "..."
        print(f"{r.spec.id:<4} {'PASS' if r.passed else 'FAIL':<6} {fig:<{width}} {r.spec.threshold}")
    doc = verify_document(rows, p)
    sm = doc["summary"]
    print(f"hpea verify: {sm['passed']} of {sm['run']} quick checks pass"
          + (f"; failing: {', '.join(sm['failed'])}" if sm["failed"] else "")
          + f"; report-only rows: {', '.join(sm['not_run'])}" + f" ({sum(wall.values()):.1f} s)")
    if out is not None:
        _write_atomic(out, json.dumps(jsonable(doc), indent=2, sort_keys=True, allow_nan=False) + "\n")
        print(f"written: {out}")
    return 0 if not sm["failed"] else 1

