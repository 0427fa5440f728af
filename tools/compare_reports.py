"""Compare the JSON files of two report folders, timing fields excluded.

``python tools/compare_reports.py DIR_A DIR_B`` prints every ``(file, json-path)`` whose value
differs (or that exists on one side only) and exits 1 if there is any. Timing fields are the
keys matching the report's ``TIMING_KEY`` (:func:`hpea_analysis.report.render.strip_timing`);
``timings.json`` holds only wall-clock figures and is skipped as a whole.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hpea_analysis.report.render import strip_timing

__all__ = ["compare", "diff_paths", "TIMING_FILES"]

#: Report files made only of wall-clock measurements (never compared).
TIMING_FILES = ("timings.json",)


def diff_paths(a, b, path: str = "") -> list[str]:
    """JSON paths (``/key/0/...``) where ``a`` and ``b`` differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            sub = f"{path}/{k}"
            if k not in a or k not in b:
                out.append(sub)
            else:
                out += diff_paths(a[k], b[k], sub)
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path} (length {len(a)} vs {len(b)})"]
        out = []
        for i, (x, y) in enumerate(zip(a, b)):
            out += diff_paths(x, y, f"{path}/{i}")
        return out
    return [] if a == b and type(a) is type(b) else [path or "/"]


def compare(dir_a, dir_b, skip=TIMING_FILES) -> list[tuple[str, str]]:
    """Every ``(file, json-path)`` differing between the JSON files of two report folders
    (files named in ``skip`` left out)."""
    dir_a, dir_b = Path(dir_a), Path(dir_b)
    names = sorted(({p.name for p in dir_a.glob("*.json")} | {p.name for p in dir_b.glob("*.json")}) - set(skip))
    out = []
    for name in names:
        fa, fb = dir_a / name, dir_b / name
        if not fa.is_file() or not fb.is_file():
            out.append((name, "(missing in " + (str(dir_a) if not fa.is_file() else str(dir_b)) + ")"))
            continue
        a = strip_timing(json.loads(fa.read_text(encoding="utf-8")))
        b = strip_timing(json.loads(fb.read_text(encoding="utf-8")))
        out += [(name, p) for p in diff_paths(a, b)]
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    diffs = compare(*argv)
    for name, path in diffs:
        print(f"{name}\t{path}")
    print(f"{len(diffs)} differing (file, json-path)", file=sys.stderr)
    return 1 if diffs else 0


if __name__ == "__main__":
    raise SystemExit(main())
