"""The ``hpea`` command line.

Every user-input error (:class:`~hpea_analysis.params.HPEAInputError`) becomes one line on
stderr, ``hpea: error: ...``, and exit status 2, with no traceback and no output written.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from hpea_analysis.params import HPEAInputError, load_params

CONTROLLERS = ("mpc1", "mpc2", "mpc3", "linear")


def _add_params(ap):
    ap.add_argument("--params", type=Path, default=None, metavar="FILE.toml",
                    help="TOML file of parameter overrides on top of Table 1")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hpea", description="HPEA analysis and verification suite "
                                 "(Rouzbeh & Bone, Actuators 2020).")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("report", help="write the full report (HTML, Markdown, figures, JSON)")
    _add_params(r)
    r.add_argument("--scenario", type=Path, default=None, metavar="FILE.toml",
                   help="reference scenario for the closed-loop sections (default: the paper-like one)")
    r.add_argument("--out", type=Path, default=Path("reports"), help="output folder (default reports/)")
    r.add_argument("--quick", action="store_true", help="shorter studies (for tests)")
    r.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars (default: on a terminal, off in CI)")

    p = sub.add_parser("params", help="validate a parameter file and print the parameter table")
    _add_params(p)

    a = sub.add_parser("audit", help="Appendix A audit: print the discrepancy table, write JSON")
    _add_params(a)
    a.add_argument("--out", type=Path, default=Path("reports"), help="folder for appendix_a.json")

    s = sub.add_parser("simulate", help="closed-loop run of one controller on the nonlinear plant")
    s.add_argument("--controller", required=True, choices=CONTROLLERS)
    src = s.add_mutually_exclusive_group()
    src.add_argument("--scenario", type=Path, metavar="FILE.toml", help="scenario file (segments)")
    src.add_argument("--reference", type=Path, metavar="FILE.csv", help="reference CSV (columns t, x_d)")
    _add_params(s)
    s.add_argument("--out", type=Path, required=True, metavar="result.json")
    s.add_argument("--timeseries", type=Path, default=None, metavar="FILE.csv")

    from hpea_analysis.bench.command import add_arguments as _bench_arguments

    b = sub.add_parser("bench", help="controller speed and closed-loop throughput against the paper "
                       "and peers (issue 7); writes reports/bench.json")
    _bench_arguments(b)

    v = sub.add_parser("verify", help="run the quick verification checks; exit 1 if any fails")
    _add_params(v)
    v.add_argument("--out", type=Path, default=None, help="write verification.json here")
    v.add_argument("--findings", type=Path, default=None, metavar="FILE.toml",
                   help="expected findings about the paper (default: hpea_analysis/data/findings.toml)")
    v.add_argument("--json", action="store_true", help="print the machine-readable table on stdout")
    return ap


def _dispatch(spec: str, args) -> int:
    mod, fn = spec.split(":")
    return int(getattr(importlib.import_module(mod), fn)(args) or 0)


def cmd_report(args) -> int:
    from hpea_analysis.report.render import Progress, ReportContext, build_report, write_report

    params = load_params(args.params)
    if args.scenario is not None:
        # validate before any simulation (no partial output)
        from hpea_analysis.sim.scenarios import load_scenario

        load_scenario(args.scenario)
    ctx = ReportContext(params=params, scenario_path=args.scenario, params_path=args.params,
                        progress=Progress(args.progress), quick=args.quick, previous_dir=args.out)
    sections = build_report(ctx)
    index = write_report(sections, args.out)
    print(f"report written: {index.resolve()}")
    return 0


def cmd_params(args) -> int:
    from hpea_analysis.params import param_table

    params = load_params(args.params)
    for row in param_table(params):
        print(f"{row['name']:<18} {str(row['value']):<32} {row['unit']:<18} {row['source']}")
    return 0


COMMANDS = {
    "report": cmd_report,
    "params": cmd_params,
    "audit": "hpea_analysis.analysis.appendix_a:cli_audit",
    "simulate": "hpea_analysis.sim.loop:cli_simulate",
    "verify": "hpea_analysis.verification:cli_verify",
    "bench": "hpea_analysis.bench.command:cli_bench",
}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    target = COMMANDS[args.command]
    try:
        return target(args) if callable(target) else _dispatch(target, args)
    except HPEAInputError as exc:
        print(f"hpea: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
