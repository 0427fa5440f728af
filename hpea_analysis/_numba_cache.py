"""Keep numba's on-disk cache of the package's kernels in step with their source.

Numba's cache (``@numba.njit(cache=True)``) keys a compiled kernel on its own source file only.
A change to a function it calls in another module (the generated plant kernels of
``model/_generated.py``, compiled into ``model/plant.py`` and ``sim/loop.py``) leaves the old
machine code in the cache, and a process loads it: results of code that no longer exists. This
happened here (2026-12-15): after an exact rewrite of the flow law (6) in ``_generated.py`` a
checkout with a warm cache passed MPC1's golden run, a fresh clone failed it.

On import of the package, :func:`refresh` hashes every module that holds or is called by a
kernel (:data:`KERNEL_SOURCES`) and compares the hash with the stamp file written beside the
cached kernels; when they differ it removes the package's cached kernels (``*.nbi``, ``*.nbc``)
there and writes the new stamp, so numba compiles afresh. It looks where numba writes: the
``__pycache__`` folder beside each source file, or, when ``NUMBA_CACHE_DIR`` is set, the same
folders below it. Removing a cache only costs a compilation; it never changes a result.
"""

from __future__ import annotations

import os
from pathlib import Path

from hpea_analysis import _sources

__all__ = ["KERNEL_SOURCES", "STAMP_NAME", "source_hash", "cache_dirs", "refresh"]

_PACKAGE = Path(__file__).resolve().parent
#: Folders and modules of the package whose source a numba kernel holds or calls.
KERNEL_SOURCES = ("model", "control", "sim", "analysis/metrics.py")
#: The stamp file written in each cache folder.
STAMP_NAME = "hpea_kernels.stamp"


def source_hash(package: Path = _PACKAGE) -> str:
    """SHA-256 (first 16 hex digits) of the sources of :data:`KERNEL_SOURCES`."""
    return _sources.source_hash(KERNEL_SOURCES, package)


def cache_dirs(package: Path = _PACKAGE, cache_root: str | None = None) -> list[Path]:
    """Where numba keeps the kernels of the package's source folders: ``__pycache__`` beside
    them, or their mirror below ``cache_root`` (``NUMBA_CACHE_DIR``)."""
    sources = sorted({p.parent for rel in KERNEL_SOURCES
                      for p in ((package / rel).rglob("*.py") if (package / rel).is_dir()
                                else [package / rel])})
    if cache_root:
        return [Path(cache_root) / d.relative_to(d.anchor) for d in sources]
    return [d / "__pycache__" for d in sources]


def refresh(package: Path = _PACKAGE, cache_root: str | None = None) -> int:
    """Remove the package's cached kernels where their stamp is not the current source hash;
    return how many files were removed. A folder that cannot be written is left alone (numba
    then uses another cache location of its own choosing)."""
    cache_root = os.environ.get("NUMBA_CACHE_DIR") if cache_root is None else cache_root
    current = source_hash(package)
    removed = 0
    for d in cache_dirs(package, cache_root):
        stamp = d / STAMP_NAME
        try:
            if stamp.read_text(encoding="ascii").strip() == current:
                continue
        except OSError:
            pass
        try:
            d.mkdir(parents=True, exist_ok=True)  # a fresh clone: stamp the folder numba will fill
            for f in list(d.glob("*.nbi")) + list(d.glob("*.nbc")):
                f.unlink(missing_ok=True)
                removed += 1
            tmp = d / f"{STAMP_NAME}.{os.getpid()}"
            tmp.write_text(current + "\n", encoding="ascii")
            os.replace(tmp, stamp)
        except OSError:
            continue
    return removed
