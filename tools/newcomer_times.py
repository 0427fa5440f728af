"""Time what a newcomer does on a fresh clone: the README's two commands and the CLI's start.

``python tools/newcomer_times.py [--rev REV ...] [--out FILE.json] [--skip-test]`` clones this
repository once per revision (default ``HEAD``) into a temporary folder and times, in order:
``make report`` (venv, install and report), a second ``hpea report`` (warm), ``hpea --version``
and ``hpea --help`` (best of five), Ctrl-C 0.3 s into ``hpea simulate`` (exit status and the
lines on stderr), and ``make test``. Several revisions are measured back to back, so a before /
after comparison shares the machine's state; each figure is printed against its goal.
The pip cache of the user is used as it is (a first install on a new machine downloads more).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tabulate import tabulate

__all__ = ["GOALS_S", "measure", "main"]

#: The newcomer's time goals in seconds (the report and test goals include the install).
GOALS_S = {"make report": 180.0, "hpea report (warm)": 60.0, "make test": 480.0,
           "hpea --version": 0.5, "hpea --help": 0.5}

REPO = Path(__file__).resolve().parents[1]


def _timed(cmd: list[str], cwd: Path, env: dict) -> tuple[float, int]:
    t0 = time.perf_counter()
    rc = subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL).returncode
    return time.perf_counter() - t0, rc


def _best_of(cmd: list[str], cwd: Path, env: dict, n: int = 5) -> tuple[float, int]:
    runs = [_timed(cmd, cwd, env) for _ in range(n)]
    return min(t for t, _ in runs), max(rc for _, rc in runs)


def _interrupt(hpea: str, cwd: Path, env: dict, after_s: float = 0.3) -> dict:
    """Ctrl-C (SIGINT) ``after_s`` into ``hpea simulate`` (MPC1 on the paper scenario, seconds
    of work, so the signal lands while it runs): exit status, stderr lines, and whether the
    command had already finished (then the signal tested nothing)."""
    p = subprocess.Popen([hpea, "simulate", "--controller", "mpc1", "--out", str(Path(cwd) / "ctrl_c.json")],
                         cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(after_s)
    finished = p.poll() is not None
    if not finished:
        p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    return {"returncode": p.returncode, "stderr_lines": len(err.strip().splitlines()),
            "finished_first": finished}


def measure(rev: str, skip_test: bool = False) -> dict:
    """Every figure for one revision, on its own fresh clone (removed afterwards)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHONPATH"))}
    env["MPLBACKEND"] = "Agg"
    with tempfile.TemporaryDirectory(prefix="hpea-newcomer-") as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "--quiet", "--no-local", str(REPO), str(clone)], check=True)
        subprocess.run(["git", "checkout", "--quiet", rev], cwd=clone, check=True)
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=clone, check=True,
                             capture_output=True, text=True).stdout.strip()
        hpea = str(clone / ".venv" / "bin" / "hpea")
        out: dict = {"rev": rev, "commit": sha, "seconds": {}, "returncode": {}}

        def record(name: str, tr: tuple[float, int]) -> None:
            out["seconds"][name], out["returncode"][name] = round(tr[0], 3), tr[1]
            print(f"{sha} {name}: {tr[0]:.1f} s (exit {tr[1]})", file=sys.stderr, flush=True)

        record("make report", _timed(["make", "report"], clone, env))
        record("hpea report (warm)", _timed([hpea, "report", "--out", "reports"], clone, env))
        record("hpea --version", _best_of([hpea, "--version"], clone, env))
        record("hpea --help", _best_of([hpea, "--help"], clone, env))
        out["ctrl_c"] = _interrupt(hpea, clone, env)
        if not skip_test:
            record("make test", _timed(["make", "test"], clone, env))
    return out


def _table(results: list[dict]) -> str:
    names = [n for n in GOALS_S if any(n in r["seconds"] for r in results)]
    rows = [[n, GOALS_S[n]] + [r["seconds"].get(n) for r in results] for n in names]
    rows.append(["Ctrl-C: exit status, stderr lines", "130, 1"]
                + [f"{r['ctrl_c']['returncode']}, {r['ctrl_c']['stderr_lines']}" for r in results])
    return tabulate(rows, headers=["step", "goal [s]"] + [f"{r['commit']} [s]" for r in results],
                    tablefmt="github")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", action="append", help="revision to measure (repeatable; default HEAD)")
    ap.add_argument("--out", type=Path, help="write the figures as JSON")
    ap.add_argument("--skip-test", action="store_true", help="leave out `make test`")
    args = ap.parse_args(argv)
    results = [measure(r, args.skip_test) for r in (args.rev or ["HEAD"])]
    print(_table(results))
    if args.out:
        args.out.write_text(json.dumps({"goals_s": GOALS_S, "results": results}, indent=1) + "\n")
    failed = [n for r in results for n, rc in r["returncode"].items() if rc != 0]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
