"""The ``hpea`` command line.

Every user-input error (:class:`~hpea_analysis.params.HPEAInputError`) becomes one line on
stderr, ``hpea: error: ...``, and exit status 2, with no traceback and no output written.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from hpea_analysis.files import OutputPathError
from hpea_analysis.constants import BACKENDS
from hpea_analysis.params import HPEAInputError, ParameterError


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
    s.add_argument("--controller", required=True, metavar="NAME",
                   help="a registered controller: the built-ins mpc1, mpc2, mpc3, linear, or one an "
                        "installed package adds (entry-point group hpea_analysis.controllers)")
    src = s.add_mutually_exclusive_group()
    src.add_argument("--scenario", type=Path, metavar="FILE.toml", help="scenario file (segments)")
    src.add_argument("--reference", type=Path, metavar="FILE.csv", help="reference CSV (columns t, x_d)")
    _add_params(s)
    s.add_argument("--out", type=Path, required=True, metavar="result.json")
    s.add_argument("--timeseries", type=Path, default=None, metavar="FILE.csv")
    s.add_argument("--solver", default=None, metavar="{" + ",".join(BACKENDS) + "}",
                   help="QP backend of an MPC behind the guard (default: the [mpcN] table's "
                        "backend, else piqp); overrides that setting")

    from hpea_analysis.bench.command import add_arguments as _bench_arguments

    b = sub.add_parser("bench", help="controller speed and closed-loop throughput against the paper "
                       "and peers (issue 7); writes reports/bench.json")
    _bench_arguments(b)

    i = sub.add_parser("identify", help="identify the paper's trajectory from its Table 2 linear "
                       "figures (issue 17); writes scenarios/ and studies/ files under --out")
    _add_params(i)
    i.add_argument("--out", type=Path, required=True, metavar="DIR")
    i.add_argument("--seed", type=int, default=0, help="Sobol seed (default 0)")
    i.add_argument("--budget", type=int, default=200, help="linear runs for the search (default 200)")
    i.add_argument("--table2-members", type=int, default=4, help="matching-set members for Table 2 "
                   "(default 4; 0: skip)")
    i.add_argument("--bound", action="append", metavar="NAME=LO:HI", help="family interval override")
    i.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    i.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None)

    v = sub.add_parser("verify", help="run the quick verification checks; exit 1 if any fails")
    _add_params(v)
    v.add_argument("--out", type=Path, default=None, help="write verification.json here")
    v.add_argument("--findings", type=Path, default=None, metavar="FILE.toml",
                   help="expected findings about the paper (default: hpea_analysis/data/findings.toml)")
    v.add_argument("--json", action="store_true", help="print the machine-readable table on stdout")
    return ap


def _load_plant(path):
    """The plant part of a parameter file; its controller tables are validated too."""
    from hpea_analysis.control.settings import load_config

    return load_config(path).params


def _dispatch(spec: str, args) -> int:
    mod, fn = spec.split(":")
    return int(getattr(importlib.import_module(mod), fn)(args) or 0)


def cmd_report(args) -> int:
    from hpea_analysis.report import Progress, ReportContext, build_report, write_report

    params = _load_plant(args.params)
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
    """``hpea params``: validate a parameter file; print the plant table, then each
    controller's settings table ``[name]``."""
    from hpea_analysis.control.settings import load_config, settings_table
    from hpea_analysis.params import param_table

    config = load_config(args.params)

    def show(rows):
        for row in rows:
            print(f"{row['name']:<18} {str(row['value']):<32} {row['unit']:<18} {row['source']}")

    show(param_table(config.params))
    for name, settings in config.settings.items():
        print(f"\n[{name}]")
        show(settings_table(settings))
    return 0


def _check_out(path: Path, what: str):
    path = Path(path)
    if path.exists() and path.is_dir():
        raise OutputPathError(f"{what} {str(path)!r} is a folder, expected a file path")
    if not path.parent.exists() or not path.parent.is_dir():
        raise OutputPathError(f"{what} {str(path)!r}: folder {str(path.parent)!r} does not exist")


def cmd_simulate(args: argparse.Namespace) -> int:
    """``hpea simulate``: validate every input, run one closed loop, write result.json (+ CSV).

    All inputs (parameters, scenario or reference, output paths) are validated before the run;
    an invalid one raises an :class:`HPEAInputError` (exit 2) and nothing is written.
    """
    from hpea_analysis.analysis.metrics import summary, timing_counts
    from hpea_analysis.control.registry import build
    from hpea_analysis.control.settings import load_config
    from hpea_analysis.model.plant import Plant
    from hpea_analysis.params import params_hash
    from hpea_analysis.sim.loop import SimOptions, check_in_stroke, simulate
    from hpea_analysis.sim.result import write_timeseries_csv
    from hpea_analysis.sim.scenarios import as_reference, load_reference_csv, load_scenario, paper_scenario

    config = load_config(getattr(args, "params", None))
    params = config.params
    if getattr(args, "reference", None) is not None:
        source = load_reference_csv(args.reference)
    elif getattr(args, "scenario", None) is not None:
        source = load_scenario(args.scenario)
    else:
        source = paper_scenario()
    _check_out(args.out, "--out")
    if getattr(args, "timeseries", None) is not None:
        _check_out(args.timeseries, "--timeseries")
    ref = as_reference(source, params.dt_plant)
    check_in_stroke(ref, params)
    settings = config.settings.get(args.controller)
    if getattr(args, "solver", None) is not None:
        if args.solver not in BACKENDS:
            raise ParameterError(f"--solver {args.solver!r}: must be one of {list(BACKENDS)}")
        if not hasattr(settings, "backend"):
            raise ParameterError(f"--solver {args.solver}: controller {args.controller!r} solves no QP")
        settings = settings.replace(backend=args.solver)
    controller = build(args.controller, params, settings)
    result = simulate(Plant(params), controller, ref, SimOptions())
    out = summary(result)
    out.update(timing_counts(result))
    out["params_hash"] = params_hash(params)
    out["reference"] = ref.source
    text = json.dumps(_json_clean(out), indent=2, sort_keys=True, allow_nan=False) + "\n"
    if getattr(args, "timeseries", None) is not None:
        write_timeseries_csv(result, args.timeseries)
    Path(args.out).write_text(text, encoding="utf-8")
    print(f"{result.controller}: RMSE {out['rmse_mm']:.2f} mm, mean|F_p| {out['mean_abs_fp_N']:.2f} N, "
          f"mean|F_e| {out['mean_abs_fe_N']:.2f} N, calc avg {out['calc_avg_ms']:.4f} ms, "
          f"max {out['calc_max_ms']:.4f} ms (first call {out['calc_first_ms']:.4f} ms, max of the "
          f"rest {out['calc_max_warm_ms']:.4f} ms) -> {args.out}")
    return 0 if result.completed else 1


def _json_clean(o):
    if isinstance(o, dict):
        return {str(k): _json_clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else str(f)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


COMMANDS = {
    "report": cmd_report,
    "params": cmd_params,
    "audit": "hpea_analysis.analysis.appendix_a:cli_audit",
    "simulate": "hpea_analysis.cli:cmd_simulate",
    "verify": "hpea_analysis.verification:cli_verify",
    "bench": "hpea_analysis.bench.command:cli_bench",
    "identify": "hpea_analysis.analysis.identify:cli_identify",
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
