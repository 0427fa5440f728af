"""A warm report: the sections of the last report reused when nothing they depend on changed.

The key is the SHA-256 of everything a report reads: every file of the package (source and
data), every file of the repository's ``studies/``, ``scenarios/`` and ``requirements/`` (and of
``./studies`` when run elsewhere), the report's own inputs (plant, scenario file, controller
settings, quick), the Python version and every installed distribution's version. Any change
recomputes the whole report: nothing is reused partially, so a reused report is the report the
same inputs would compute, except for the wall-clock figures, which are those measured when it
was computed (the report's first lines say so, with the time). ``hpea report --no-cache``
recomputes regardless. Kept as one pickle in ``<out>/.cache/``, figures already rendered.
"""

from __future__ import annotations

import hashlib
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

from hpea_analysis._sources import hash_files
from hpea_analysis.report.blocks import Figure, Section, Text

__all__ = ["CACHE_DIR", "report_key", "cached_report", "input_folders"]

#: The cache's folder inside the report's output folder.
CACHE_DIR = ".cache"
_PACKAGE = Path(__file__).resolve().parents[1]
_REPO = _PACKAGE.parent
#: Files that are not inputs: compiled bytecode, SQLite's transient journals.
_SKIP_SUFFIXES = (".pyc", "-wal", "-shm", "-journal")


def input_folders() -> list[Path]:
    """The folders whose files a report reads besides the package (distinct, existing)."""
    out: list[Path] = []
    for p in (_REPO / "studies", _REPO / "scenarios", _REPO / "requirements", Path.cwd() / "studies"):
        p = p.resolve()
        if p.is_dir() and p not in out:
            out.append(p)
    return out


def _hash_tree(h, root: Path) -> None:
    """Every input file below ``root`` (no bytecode, journal or cache), in
    :func:`~hpea_analysis._sources.hash_files`'s layout."""
    hash_files(h, [f for f in sorted(root.rglob("*"))
                   if f.is_file() and "__pycache__" not in f.parts and not f.name.endswith(_SKIP_SUFFIXES)
                   and CACHE_DIR not in f.relative_to(root).parts], root)


def report_key(ctx, folders=None, variant: str = "report") -> str:
    """The SHA-256 (hex) of everything the report of ``ctx`` reads (see the module docstring);
    ``variant`` names what is built (a caller building other sections than ``hpea report``'s
    passes its own, so the two never share a cache entry)."""
    from importlib import metadata

    h = hashlib.sha256()
    h.update(variant.encode() + b"\0" + sys.version.encode())
    dists = sorted({(d.metadata["Name"] or "", d.version) for d in metadata.distributions()})
    h.update(repr(dists).encode())
    for root in [_PACKAGE, *(input_folders() if folders is None else folders)]:
        h.update(b"\x01" + str(root.name).encode())
        _hash_tree(h, Path(root))
    scenario = getattr(ctx, "scenario_path", None)
    own = {"params": ctx.params.to_dict(), "quick": bool(ctx.quick),
           "settings": {n: s.to_dict() for n, s in sorted(dict(ctx.settings).items())},
           "scenario": None if scenario is None else Path(scenario).read_bytes().hex()}
    h.update(repr(sorted(own.items())).encode())
    return h.hexdigest()


def _rendered(sections: list[Section]) -> list[Section]:
    """The sections with every figure rendered to its PNG bytes (what is written and kept)."""
    from hpea_analysis.report.render import _png

    for s in sections:
        s.blocks = [replace(b, fig=_png(b.fig)) if isinstance(b, Figure) and not isinstance(b.fig, bytes)
                    else b for b in s.blocks]
    return sections


def cached_report(ctx, out: Path, build: Callable, use_cache: bool = True, log=None,
                  folders=None, variant: str = "report") -> tuple[list[Section], bool]:
    """``(sections, reused)``: the sections of the report of ``ctx``, from ``out``'s cache when
    its key matches (``reused``), else ``build(ctx)``, then kept in the cache. A cache that
    cannot be read is recomputed, one that cannot be written is not kept: each says so in a
    line, neither stops the report."""
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    folder = Path(out) / CACHE_DIR
    if not use_cache:
        return _rendered(build(ctx)), False
    t0 = time.perf_counter()
    key = report_key(ctx, folders, variant)
    path = folder / f"report-{key[:16]}.pkl"
    if path.exists():
        try:
            with open(path, "rb") as fh:
                doc = pickle.load(fh)
            if doc.get("key") != key:
                raise ValueError("key mismatch")
        except Exception as exc:  # a damaged or foreign file: recomputed, said
            log(f"report: the cache {path} cannot be used ({type(exc).__name__}: {exc}); recomputing")
        else:
            sections = doc["sections"]
            note = (f"This report reuses the sections computed at {doc['computed_at']} (the same code, "
                    "inputs, studies and installed packages; cache key "
                    f"{key[:16]}): every figure is the one computed then, and the wall-clock "
                    "figures are those measured then. `hpea report --no-cache` recomputes them.")
            sections[0].blocks.insert(0, Text(note))
            sections[0].timings["report_cache"] = {"reused": True, "computed_at": doc["computed_at"],
                                                   "key_s": round(time.perf_counter() - t0, 3)}
            log(f"report: reusing the sections computed at {doc['computed_at']} (cache key {key[:16]}); "
                "--no-cache recomputes")
            return sections, True
    sections = _rendered(build(ctx))
    sections[0].timings["report_cache"] = {"reused": False, "key_s": round(time.perf_counter() - t0, 3)}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        blob = pickle.dumps({"key": key, "computed_at": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
                             "sections": sections}, protocol=pickle.HIGHEST_PROTOCOL)
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(blob)
        tmp.replace(path)
        for old in folder.glob("report-*.pkl"):
            if old != path:
                old.unlink()
    except Exception as exc:  # not kept: the next report recomputes
        log(f"report: the cache was not written ({type(exc).__name__}: {exc}); the next report "
            "recomputes")
    return sections, False
