"""The one place the package writes files: strict JSON, atomic writes, groups of files.

It sits at the bottom of the import graph, so every command (``hpea simulate``, ``report``,
``audit``, ``bench``, ``verify``, ``identify``) writes through the same code (V28).

Strict JSON
    :func:`json_clean` is the one cleaner: dict keys become strings, tuples lists, numpy
    scalars and arrays Python values, paths strings, objects with ``to_json()`` their JSON.
    A non-finite float (NaN, +inf, -inf) becomes ``null``, never a string, so every file parses
    with a standard parser. The reason goes beside it: a dict member ``KEY`` that was
    non-finite gains the sibling ``KEY_reason`` (:data:`REASON_SUFFIX`) holding the producer's
    own reason when the dict already has that key (e.g. ``"calc_max_ms": null,
    "calc_max_ms_reason": "no samples"``), else the generic :data:`NONFINITE_REASONS` text of
    the value ("not a number", "positive infinity", "negative infinity"). A non-finite element
    of a list is a bare ``null`` (a list has no place for a sibling). :func:`canonical_json` is the text of a
    file: indent 2, sorted keys, trailing newline, ``allow_nan=False``.

Atomic writes
    :func:`write_json`, :func:`write_text` and :func:`write_bytes` write into a temporary file
    in the target's folder (``.NAME.XXXX.tmp``), flush and ``fsync`` it, and rename it over the
    target (:func:`os.replace`, atomic on POSIX). Any failure or interruption (``OSError``,
    ``KeyboardInterrupt``) removes the temporary file and leaves the previous target as it was.
    An ``OSError`` names the target path, so ``hpea: error: ...`` tells the user which output
    failed.

Groups
    :class:`AtomicGroup` writes files that belong together (``hpea simulate``'s result JSON and
    timeseries CSV, a report's HTML, Markdown, PNG and JSON): every member goes to its own
    temporary file first; only when the ``with`` block ends without an exception are they all
    renamed into place, and a failure during the renames rolls the renamed ones back, so the
    members are all new or all old.

Output checks
    :func:`check_output_file` and :func:`check_output_dir` are run before any simulation: a
    folder that does not exist, is a file, or cannot be written raises :class:`OutputPathError`
    (an input error: one line, exit 2, nothing computed).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hpea_analysis.params import HPEAInputError

__all__ = ["OutputPathError", "REASON_SUFFIX", "NONFINITE_REASONS", "json_clean", "canonical_json",
           "write_json", "write_text", "write_bytes", "AtomicGroup", "check_output_file",
           "check_output_dir", "temp_files", "toml_value"]

#: Suffix of the sibling key that gives the reason a dict member is ``null`` (non-finite).
REASON_SUFFIX = "_reason"

#: Generic reasons for a non-finite float written as ``null`` (when the producer gave none).
NONFINITE_REASONS = {"nan": "not a number", "inf": "positive infinity", "-inf": "negative infinity"}

#: Prefix and suffix of the temporary files of this module (see :func:`temp_files`).
TEMP_PREFIX = "."
TEMP_SUFFIX = ".tmp"


class OutputPathError(HPEAInputError):
    """An output path cannot be written (missing folder, is a folder, is a file, read-only)."""


# ---------------------------------------------------------------------------- strict JSON

def _nonfinite_reason(f: float) -> str:
    return NONFINITE_REASONS["nan" if math.isnan(f) else ("inf" if f > 0 else "-inf")]


def _as_float(obj) -> float | None:
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    return None


def json_clean(obj: Any) -> Any:
    """``obj`` as plain, strict JSON data (see the module docstring for the conventions).

    Parameters
    ----------
    obj : Any
        Dicts, lists, tuples, str, int, float, bool, None, numpy scalars and arrays, paths and
        objects with a ``to_json()`` method, nested.

    Returns
    -------
    Any
        The same data with only JSON types; non-finite floats as ``None`` (and a
        ``KEY_reason`` sibling in dicts).
    """
    if isinstance(obj, Mapping):
        out: dict[str, Any] = {}
        reasons: dict[str, str] = {}
        for k, v in obj.items():
            key = str(k)
            f = _as_float(v)
            if f is not None and not math.isfinite(f):
                out[key] = None
                reasons[key + REASON_SUFFIX] = _nonfinite_reason(f)
            else:
                out[key] = json_clean(v)
        for rk, text in reasons.items():
            given = out.get(rk)
            out[rk] = given if isinstance(given, str) and given else text
        return out
    if isinstance(obj, (list, tuple)):
        return [json_clean(v) for v in obj]
    if hasattr(obj, "to_json"):
        return json_clean(obj.to_json())
    if isinstance(obj, np.ndarray):
        return json_clean(obj.tolist())
    f = _as_float(obj)
    if f is not None:
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def canonical_json(obj: Any) -> str:
    """The text of a JSON file: :func:`json_clean`, indent 2, sorted keys, trailing newline."""
    return json.dumps(json_clean(obj), indent=2, sort_keys=True, allow_nan=False) + "\n"


# ---------------------------------------------------------------------------- atomic writes

def _file_mode() -> int:
    """The mode a plainly created file would get (0o666 without the umask bits)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _target_error(exc: OSError, path: Path) -> OSError:
    """``exc`` re-made to name the target (not the temporary file)."""
    return type(exc)(exc.errno, exc.strerror or str(exc), str(path)) if exc.errno else exc


def _write_temp(path: Path, data: bytes) -> Path:
    """``data`` in a new temporary file beside ``path`` (flushed, synced); its path. On any
    failure the temporary file is removed and an ``OSError`` names ``path``."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{TEMP_PREFIX}{path.name}.", suffix=TEMP_SUFFIX)
    except OSError as exc:
        raise _target_error(exc, path) from exc
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _file_mode())
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _target_error(exc, path) from exc
        raise
    return Path(tmp)


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    with AtomicGroup() as group:
        group.write_bytes(path, data)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as strict canonical JSON (:func:`canonical_json`) to ``path`` atomically."""
    write_text(path, canonical_json(obj))


class AtomicGroup:
    """Files that are all new or all old: a context manager.

    Each ``write_*`` call writes its member to a temporary file at once (so a full disk or a
    size limit fails inside the block); leaving the block without an exception renames every
    member into place, in the order written. If a rename fails (or is interrupted), the members
    already renamed are restored from backups (hard links, or copies where links are not
    supported) and the error is raised. An exception inside the block removes every temporary
    file and changes nothing.

    Examples
    --------
    >>> with AtomicGroup() as g:                       # doctest: +SKIP
    ...     g.write_json(out / "result.json", summary)
    ...     g.write_text(out / "timeseries.csv", csv_text)
    """

    def __init__(self) -> None:
        self._members: list[tuple[Path, Path]] = []  # (temporary file, target)

    def __enter__(self) -> AtomicGroup:
        return self

    def write_bytes(self, path: Path, data: bytes) -> None:
        """Stage ``data`` for ``path``."""
        path = Path(path)
        if any(os.path.abspath(t) == os.path.abspath(path) for _, t in self._members):
            raise OutputPathError(f"{str(path)!r} is named twice among the files of one output")
        self._members.append((_write_temp(path, data), path))

    def write_text(self, path: Path, text: str) -> None:
        """Stage ``text`` (UTF-8) for ``path``."""
        self.write_bytes(path, text.encode("utf-8"))

    def write_json(self, path: Path, obj: Any) -> None:
        """Stage ``obj`` as strict canonical JSON for ``path``."""
        self.write_text(path, canonical_json(obj))

    def _discard(self) -> None:
        for tmp, _ in self._members:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        self._members = []

    def _commit(self) -> None:
        backups: list[tuple[Path, Path | None]] = []  # (target, backup or None if it was new)
        done: list[Path] = []
        try:
            for _, target in self._members:
                backups.append((target, _backup(target) if target.exists() else None))
            for tmp, target in self._members:
                try:
                    os.replace(tmp, target)
                except OSError as exc:
                    raise _target_error(exc, target) from exc
                done.append(target)
        except BaseException:
            for target, backup in backups:
                if target not in done:
                    continue
                with contextlib.suppress(OSError):
                    if backup is None:
                        os.unlink(target)
                    else:
                        os.replace(backup, target)
            raise
        finally:
            for _, backup in backups:
                if backup is not None:
                    with contextlib.suppress(OSError):
                        os.unlink(backup)
            self._discard()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self._commit()
        else:
            self._discard()


def _backup(target: Path) -> Path:
    """A hard link (or a copy) of ``target`` beside it, for the rollback of a group."""
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f"{TEMP_PREFIX}{target.name}.", suffix=".bak" + TEMP_SUFFIX)
    os.close(fd)
    os.unlink(tmp)
    try:
        os.link(target, tmp)
    except OSError:
        shutil.copy2(target, tmp)
    return Path(tmp)


def temp_files(folder: Path) -> list[Path]:
    """The temporary files this module may leave in ``folder`` (none, unless a process was
    killed with SIGKILL mid-write); the tests check this list is empty after a failure."""
    return sorted(p for p in Path(folder).iterdir()
                  if p.name.startswith(TEMP_PREFIX) and p.name.endswith(TEMP_SUFFIX))


# ---------------------------------------------------------------------------- output checks

def _probe_writable(folder: Path, what: str, path: Path) -> None:
    """Create and remove a temporary file in ``folder``: the real test of writability (file
    modes, read-only mounts, and root's override all included)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=TEMP_PREFIX + "probe.", suffix=TEMP_SUFFIX)
    except OSError as exc:
        raise OutputPathError(f"{what} {str(path)!r}: folder {str(folder)!r} is not writable "
                              f"({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_file(path: Path, what: str) -> Path:
    """Check that the file ``path`` can be written, before any work starts.

    Raises :class:`OutputPathError` when ``path`` is a folder, its folder does not exist or is
    not a folder, or the folder is not writable. Returns ``path`` as a :class:`Path`.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {str(path)!r} is a folder, expected a file path")
    if not path.parent.is_dir():
        state = "is not a folder" if path.parent.exists() else "does not exist"
        raise OutputPathError(f"{what} {str(path)!r}: folder {str(path.parent)!r} {state}")
    _probe_writable(path.parent, what, path)
    return path


def check_output_dir(path: Path, what: str) -> Path:
    """Check that the folder ``path`` exists and is writable, or can be created.

    Raises :class:`OutputPathError` when ``path`` (or one of its parents) is a file, or the
    folder (or, for a folder still to be created, its nearest existing parent) is not
    writable. Nothing is created. Returns ``path`` as a :class:`Path`.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{what} {str(path)!r} is a file, expected a folder")
    if path.is_dir():
        _probe_writable(path, what, path)
        return path
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputPathError(f"{what} {str(path)!r}: {str(parent)!r} is a file, expected a folder")
    _probe_writable(parent, what, path)
    return path


def toml_value(v) -> str:
    """``v`` as one TOML value on one line: tomli-w's literal for a scalar (strings escaped,
    ``nan``, ``inf``), an array inline (tomli-w would spread it over one line per element)."""
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    import tomli_w

    return tomli_w.dumps({"v": v}).split(" = ", 1)[1].rstrip("\n")
