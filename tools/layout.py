"""The package's layout at a revision: one line per module (its docstring's first sentence) and
the line counts of the core (model, control, sim) against the rest.

``python tools/layout.py [--rev REV] [--before REV] [--markdown]`` reads the files from git, so
any two revisions compare without a checkout; ``--before`` adds that revision's counts beside
``--rev``'s (default ``HEAD``). A module without a docstring is listed as such, never skipped.
"""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from pathlib import Path

from tabulate import tabulate

__all__ = ["CORE", "modules", "first_sentence", "counts", "main"]

PACKAGE = "hpea_analysis"
#: The core of the package: the plant, its controllers and the loop that joins them.
CORE = ("model", "control", "sim")


def _git(*args: str, cwd: Path) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout


def modules(rev: str, repo: Path) -> dict[str, str]:
    """``{path: source}`` of every Python file of the package at ``rev``."""
    paths = [p for p in _git("ls-tree", "-r", "--name-only", rev, "--", PACKAGE, cwd=repo).splitlines()
             if p.endswith(".py")]
    return {p: _git("show", f"{rev}:{p}", cwd=repo) for p in paths}


#: A longer first sentence is cut here, with an ellipsis.
WIDTH = 110


def first_sentence(source: str, width: int = WIDTH) -> str:
    """The module docstring's first sentence on one line, at most ``width`` characters
    (``"(no docstring)"`` without one; ``"(does not parse)"`` for a file Python cannot read)."""
    try:
        doc = ast.get_docstring(ast.parse(source))
    except SyntaxError:
        return "(does not parse)"
    if not doc:
        return "(no docstring)"
    para = " ".join(doc.split("\n\n")[0].split())
    end = para.find(". ")
    text = para if end < 0 else para[:end + 1]
    return text if len(text) <= width else text[:width - 1].rstrip() + "\u2026"


def part_of(path: str) -> str:
    """``"core"`` for a module under one of :data:`CORE`, else ``"rest"``."""
    parts = Path(path).parts
    return "core" if len(parts) > 2 and parts[1] in CORE else "rest"


def counts(files: dict[str, str]) -> dict[str, dict[str, int]]:
    """Modules and lines (all lines, as ``wc -l``) of the core and of the rest."""
    out = {k: {"modules": 0, "lines": 0} for k in ("core", "rest", "total")}
    for path, src in files.items():
        n = src.count("\n") + (0 if src.endswith("\n") or not src else 1)
        for k in (part_of(path), "total"):
            out[k]["modules"] += 1
            out[k]["lines"] += n
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="HEAD", help="revision to describe (default HEAD)")
    ap.add_argument("--before", default=None, help="a revision whose line counts to show beside")
    ap.add_argument("--markdown", action="store_true", help="tables as GitHub Markdown")
    ap.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1])
    args = ap.parse_args(argv)
    fmt = "github" if args.markdown else "simple"
    try:
        now = modules(args.rev, args.repo)
        before = modules(args.before, args.repo) if args.before else None
    except subprocess.CalledProcessError as exc:
        print(f"layout: git failed: {exc.stderr.strip() or exc}", file=sys.stderr)
        return 2
    rows = [[p.removeprefix(PACKAGE + "/"), src.count("\n"), first_sentence(src)]
            for p, src in sorted(now.items())]
    print(tabulate(rows, headers=["module", "lines", "what"], tablefmt=fmt))
    c = counts(now)
    head = ["", f"modules {args.rev}", f"lines {args.rev}"]
    table = [[k, c[k]["modules"], c[k]["lines"]] for k in c]
    if before is not None:
        b = counts(before)
        head += [f"modules {args.before}", f"lines {args.before}"]
        table = [r + [b[r[0]]["modules"], b[r[0]]["lines"]] for r in table]
    print()
    print(tabulate(table, headers=head, tablefmt=fmt))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
