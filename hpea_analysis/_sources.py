"""A hash of some of the package's source files: what the study's code version
(:func:`hpea_analysis.study.plan.code_version`) and the numba cache's stamp
(:mod:`hpea_analysis._numba_cache`) are made of."""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["PACKAGE", "source_hash"]

#: The package's folder.
PACKAGE = Path(__file__).resolve().parent


def source_hash(sources, package: Path = PACKAGE) -> str:
    """SHA-256 (first 16 hex digits) over the ``*.py`` files of ``sources`` (folders, searched
    recursively, and modules, relative to ``package``; a missing one is skipped), each file's
    relative path and bytes in sorted order within each source."""
    h = hashlib.sha256()
    for rel in sources:
        p = package / rel
        files = sorted(p.rglob("*.py")) if p.is_dir() else ([p] if p.exists() else [])
        for f in files:
            h.update(str(f.relative_to(package)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]
