"""The ``hpea`` command line.

Every user-input error (:class:`~hpea_analysis.params.HPEAInputError`) becomes one line on
stderr, ``hpea: error: ...``, and exit status 2, with no traceback and no output written; the
output paths are among the inputs checked before any work (writable folder, file or folder as
the option expects). An IO error while writing (full disk, file-size limit, a folder made
read-only meanwhile) becomes one line naming the path and exit status 74 (``EX_IOERR``);
Ctrl-C becomes one line and exit status 130, at any moment after the command starts (also
during the imports of a subcommand's code), never a traceback. Every output is written atomically
(:mod:`hpea_analysis.files`), so neither leaves a partial or truncated file (V28).

The parser is plain data: building it imports no numerical package (numpy, scipy, numba,
python-control, matplotlib, Dask) and none of the subcommands' modules, so ``hpea --help``,
``hpea --version`` and ``hpea <command> --help`` are instant; each subcommand's code is imported
when it runs (:data:`COMMANDS`). ``tests/test_cli_start.py`` holds this contract.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import math
import os
import re
import signal
import sys
from pathlib import Path

# Light modules only (no numpy): the package's own __init__ already imports params.
from hpea_analysis import __version__
from hpea_analysis.constants import CONTROLLER_NAMES, BACKENDS, FORMULATIONS
from hpea_analysis.params import HPEAInputError, ParameterError

#: The defaults ``hpea bench`` shows in its options, copied here so that building the parser
#: does not import the benchmark (its modules import the controllers, scipy and numba). The
#: names are those of :mod:`hpea_analysis.bench`, where the values live;
#: ``tests/test_cli_start.py`` checks that the options below equal
#: :func:`hpea_analysis.bench.command.add_arguments`'s.
_BENCH_DEFAULTS = {
    "V18_MIN_SAMPLES": 10_000,  # bench.goals: V18's minimum of timed calls
    "PEER_NAMES": ("piqp_dense", "piqp_sparse", "daqp", "osqp", "cvxpy"),  # bench.peers
    "CONTROLLERS": CONTROLLER_NAMES,  # bench.names
    "HORIZONS": (15, 30, 60, 120),  # bench.horizon
    "GROWTH_DURATION_S": 0.1,  # bench.horizon [s]
    "GROWTH_ROUNDS": 3,  # bench.horizon
    "ROUNDS": 3,  # bench.study_throughput
}


def _add_cluster(p, folder: str | None) -> None:
    """The options of a command that runs on Dask (into a resumable folder, unless None)."""
    if folder is not None:
        p.add_argument("--out", type=Path, required=True, metavar="DIR", help=folder)
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (default: an embedded LocalCluster)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the embedded cluster (default: one per core)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: on a terminal)")


def _add_params(ap):
    ap.add_argument("--params", type=Path, default=None, metavar="FILE.toml",
                    help="TOML file of parameter overrides on top of Table 1")


def _bench_arguments(ap) -> None:
    """The options of ``hpea bench``: :func:`hpea_analysis.bench.command.add_arguments` as
    plain data (same names, types, defaults and help)."""
    d = _BENCH_DEFAULTS
    ap.add_argument("--out", type=Path, default=None,
                    help="bench document to write (default $HPEA_BENCH_JSON, else reports/bench.json, "
                         "where `hpea report` with its default --out reads it)")
    ap.add_argument("--params", type=Path, default=None, metavar="FILE.toml",
                    help="TOML file of parameter overrides on top of Table 1")
    ap.add_argument("--samples", type=int, default=d["V18_MIN_SAMPLES"],
                    help="timed calls per controller (whole passes of the recorded samples; "
                         f"default {d['V18_MIN_SAMPLES']}, V18's minimum)")
    ap.add_argument("--peer-samples", type=int, default=None, help="timed calls per peer (default --samples)")
    ap.add_argument("--peers", default=",".join(d["PEER_NAMES"]),
                    help=f"comma-separated peers ({', '.join(d['PEER_NAMES'])}) or 'none'")
    ap.add_argument("--controllers", default=",".join(d["CONTROLLERS"]),
                    help=f"comma-separated controllers ({', '.join(d['CONTROLLERS'])})")
    ap.add_argument("--no-plant", action="store_true", help="skip the plant-alone throughput")
    ap.add_argument("--horizons", default=",".join(map(str, d["HORIZONS"])),
                    help="N_p values of the per-sample time growth stage (its goal needs "
                         "15 and 120) or 'none'")
    ap.add_argument("--horizon-duration", type=float, default=d["GROWTH_DURATION_S"], metavar="S",
                    help=f"length of the N_p growth scenario [s] (default {d['GROWTH_DURATION_S']:g})")
    ap.add_argument("--horizon-rounds", type=int, default=d["GROWTH_ROUNDS"], metavar="N",
                    help="interleaved rounds of the N_p growth stage (horizons ascending, then "
                         f"descending, ...; a row's median is the median round's; default {d['GROWTH_ROUNDS']})")
    ap.add_argument("--study-cases", type=int, default=8, metavar="N",
                    help="cases of the fixed study (x 2 controllers) timed on 1 and 2 Dask workers "
                         "(default 8, 0 skips)")
    ap.add_argument("--study-rounds", type=int, default=d["ROUNDS"], metavar="N",
                    help=f"interleaved rounds of the study throughput (1, 2, 1, 2, ...; the median "
                         f"round counts; default {d['ROUNDS']})")
    ap.add_argument("--sched", choices=("auto", "fifo", "normal"), default="auto",
                    help="scheduling policy of the timed loops (see the module docstring)")
    ap.add_argument("--fail-on-goals", action="store_true", help="exit 1 when a goal is not met")


def _probe_parsers(b) -> None:
    """``hpea bench PROBE``: the probes of :mod:`hpea_analysis.bench.probes` (the same names as
    its ``PROBES``), each with its options; without a probe, the full benchmark."""
    probes = b.add_subparsers(dest="probe", metavar="PROBE", required=False,
                              title="probes (one question each; printed, nothing written)")

    def probe(name, help_):
        p = probes.add_parser(name, help=help_, description=help_)
        p.add_argument("--json", action="store_true", help="print the probe's document as JSON only")
        return p

    p = probe("plant", "plant steps per second on one core, against the goal of 1,000,000")
    p.add_argument("--steps", type=int, default=200_000, help="steps per run (default 200000)")
    p.add_argument("--repeats", type=int, default=7, help="runs; the median counts (default 7)")
    p = probe("forms", "per-sample controller time against the horizon, condensed against sparse, "
                       "interleaved round by round")
    p.add_argument("--horizons", default="15,30,60,120", help="N_p values (default 15,30,60,120)")
    p.add_argument("--controllers", default="mpc1,mpc2,mpc3", help="MPCs (default mpc1,mpc2,mpc3)")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    p = probe("plan", "a study's planning cost per case: the reference plan against the fast plan, "
                      "interleaved")
    p.add_argument("--spec", type=Path, default=Path("studies/monte_carlo.toml"), metavar="STUDY.toml",
                   help="the study planned (default studies/monte_carlo.toml)")
    p.add_argument("--cases", type=int, default=500, help="cases planned per round (default 500)")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    p = probe("conditioning", "MPC1's condensed Hessian, exact changes of variables, and its recorded "
                              "QPs per form and backend")
    p.add_argument("--samples", type=int, default=300, help="recorded QPs replayed (default 300)")
    p = probe("daqp", "a DAQP solve through daqp.solve, through our session and from compiled code, "
                      "on recorded QPs, interleaved")
    p.add_argument("--controllers", default="mpc1,mpc2,mpc3", help="MPCs (default mpc1,mpc2,mpc3)")
    p.add_argument("--samples", type=int, default=400, help="recorded QPs per MPC (default 400)")
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")


def _name_list(text: str) -> list[str]:
    """``"a,b"`` -> ``["a", "b"]``; ``"none"`` (or nothing) -> ``[]``. The names are checked
    where they are defined, when the command runs."""
    if text.strip() in ("", "none"):
        return []
    return [p.strip() for p in text.split(",") if p.strip()]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hpea", description="HPEA analysis and verification suite "
                                 "(Rouzbeh & Bone, Actuators 2020).")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("report", help="write the full report (HTML, Markdown, figures, JSON)")
    _add_params(r)
    r.add_argument("--scenario", type=Path, default=None, metavar="FILE.toml",
                   help="reference scenario of Table 2 and the figures (default: the identified paper "
                   "trajectory, scenarios/paper_identified.toml)")
    r.add_argument("--out", type=Path, default=Path("reports"), help="output folder (default reports/)")
    r.add_argument("--quick", action="store_true", help="shorter studies (for tests)")
    r.add_argument("--cache", action=argparse.BooleanOptionalAction, default=True,
                   help="reuse the last report's sections when the code, inputs, studies and installed "
                   "packages are unchanged (default on; --no-cache recomputes)")
    r.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars (default: on a terminal, off in CI)")

    p = sub.add_parser("params", help="validate a parameter file and print the parameter table")
    _add_params(p)

    sub.add_parser("scenarios", help="list the shipped scenarios (hpea_analysis/data/scenarios) with "
                   "their segments")

    a = sub.add_parser("audit", help="Appendix A audit: print the discrepancy table (and write JSON "
                       "with --out)")
    _add_params(a)
    a.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for appendix_a.json (default: print only, write nothing)")

    s = sub.add_parser("simulate", help="closed-loop run of one controller on the nonlinear plant")
    s.add_argument("--controller", required=True, metavar="NAME",
                   help="a registered controller: the paper's mpc1, mpc2, mpc3, linear; ours, ofmpc (the "
                        "offset-free MPC: MPC3 with integrating disturbances and a Kalman filter, not one of "
                        "the paper's); or one an installed package adds (entry-point group "
                        "hpea_analysis.controllers)")
    src = s.add_mutually_exclusive_group()
    src.add_argument("--scenario", type=Path, metavar="FILE.toml", help="scenario file (segments)")
    src.add_argument("--reference", type=Path, metavar="FILE.csv", help="reference CSV (columns t, x_d)")
    _add_params(s)
    s.add_argument("--out", type=Path, required=True, metavar="result.json")
    s.add_argument("--timeseries", type=Path, default=None, metavar="FILE.csv")
    s.add_argument("--solver", default=None, metavar="{" + ",".join(BACKENDS) + "}",
                   help="QP backend of an MPC behind the guard (default: the [mpcN] table's "
                        "backend, else piqp); overrides that setting")
    s.add_argument("--formulation", default=None, metavar="{" + ",".join(FORMULATIONS) + "}",
                   help="an MPC's QP form: condensed (dense, cost ~N_p^3), sparse (stage-wise, "
                        "~N_p; PIQP only) or auto (sparse for long horizons; the default, "
                        "condensed at N_p = 15); overrides the [mpcN] table's formulation")
    s.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr for runs longer than a few seconds (default: on a "
                        "terminal, off in CI)")
    s.add_argument("--noise", type=Path, default=None, metavar="FILE.toml",
                   help="sensor noise of the run: a [noise] table and its generator's seed (as "
                        "`hpea falsify` writes for each counterexample)")
    s.add_argument("--requirements", type=Path, default=None, metavar="FILE.toml",
                   help="STL requirements (e.g. requirements/hpea.toml): print each one's robustness "
                        "and add them to result.json")

    b = sub.add_parser("bench", help="controller speed and closed-loop throughput against the paper "
                       "and peers; writes reports/bench.json (or one focused probe: hpea bench PROBE)")
    _bench_arguments(b)
    _probe_parsers(b)

    i = sub.add_parser("identify", help="identify the paper's trajectory from its Table 2 linear "
                       "figures; writes scenarios/ and studies/ files under --out")
    _add_params(i)
    i.add_argument("--out", type=Path, required=True, metavar="DIR")
    i.add_argument("--seed", type=int, default=0, help="Sobol seed (default 0)")
    i.add_argument("--budget", type=int, default=200, help="linear runs for the search (default 200)")
    i.add_argument("--table2-members", type=int, default=4, help="matching-set members for Table 2 "
                   "(default 4; 0: skip)")
    i.add_argument("--bound", action="append", metavar="NAME=LO:HI", help="family interval override")
    i.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    i.add_argument("--family", choices=("wide", "v1"), default="wide",
                   help="trajectory family: wide (Section 4's words: steps, sines, levels, rests; "
                   "default) or v1 (the first identification's eight parameters)")
    i.add_argument("--admissible", action=argparse.BooleanOptionalAction, default=True,
                   help="keep only members on which the certified lower bound allows the paper's "
                   "MPC figures (default on)")
    i.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None)

    st = sub.add_parser("study", help="a study: many closed-loop runs on Dask, resumable, stored in "
                        "DIR/study.sqlite with rows.csv, rows.json and summary.json")
    st.add_argument("study", type=Path, metavar="STUDY.toml")
    _add_cluster(st, "study folder")
    st.add_argument("--batch", type=int, default=1, metavar="N", help="runs per Dask task (default 1)")

    tu = sub.add_parser("tune", help="equal-budget tuning of the controllers with optuna on Dask, "
                        "resumable, stored in DIR/tune.sqlite with DIR/tuning.json")
    tu.add_argument("tune", type=Path, metavar="TUNE.toml")
    _add_cluster(tu, "tuning folder")

    fa = sub.add_parser("falsify", help="search the reference family, plant uncertainty and sensor noise "
                        "for runs that violate STL requirements (optuna on Dask, resumable, DIR/study.sqlite "
                        "with DIR/falsification.json and counterexamples)")
    fa.add_argument("spec", type=Path, metavar="SPEC.toml")
    _add_cluster(fa, "falsification folder")

    rc = sub.add_parser("recertify", help="rerun a sample of the stored studies' runs on the current code; "
                        "when every row is equal, record that this source behaves as the studies' code "
                        "version (hpea_analysis/data/code_equivalence.toml)")
    rc.add_argument("studies", nargs="*", metavar="STUDY.toml[:DIR]",
                    help="the studies (folder: the file's path without .toml unless given; default "
                         "every studies/NAME.toml with a store in studies/NAME)")
    rc.add_argument("--sample", type=int, default=2, metavar="K",
                    help="stored runs rerun per controller and study (default 2)")
    rc.add_argument("--all", action="store_true", help="rerun every stored run of the plans")
    rc.add_argument("--as", dest="as_version", default=None, metavar="VERSION",
                    help="the code version to compare with (default: the one most stores were last "
                         "computed at)")
    rc.add_argument("--seed", type=int, default=0, help="which runs the sample takes (default 0)")
    rc.add_argument("--dry-run", action="store_true", help="compare only; record nothing")
    _add_cluster(rc, None)

    v = sub.add_parser("verify", help="run the quick verification checks; exit 1 if any fails")
    _add_params(v)
    v.add_argument("--out", type=Path, default=None, help="write verification.json here")
    v.add_argument("--findings", type=Path, default=None, metavar="FILE.toml",
                   help="expected findings about the paper (default: hpea_analysis/data/findings.toml)")
    v.add_argument("--json", action="store_true", help="print the machine-readable table on stdout")

    def _scenario_and_params(parser):
        parser.add_argument("--scenario", type=Path, default=None, metavar="FILE.toml",
                            help="reference scenario (default: scenarios/paper_identified.toml)")
        _add_params(parser)

    lim = sub.add_parser("limit", help="certified lower bound on the position RMSE any controller can "
                         "reach (convex relaxation, dual-certified)")
    _scenario_and_params(lim)
    lim.add_argument("--tightenings", type=_name_list, default=None, metavar="fp_rate,stroke|none",
                     help="comma-separated tightenings of the relaxation (fp_rate, stroke) or 'none' "
                          "(default: the table of none, each and both)")
    lim.add_argument("--out", type=Path, default=None, metavar="FILE.json",
                     help="write the bounds as JSON here (default: print only)")

    ach = sub.add_parser("achievable", help="best tracking the nonlinear plant can reach with the future "
                         "known (CasADi/IPOPT trajectory optimisation, replayed on the plant)")
    _scenario_and_params(ach)
    ach.add_argument("--control-dt", type=float, default=None, metavar="SECONDS",
                     help="hold of each optimised input [s], a multiple of the plant step "
                          "(default: hpea_analysis.analysis.achievable.DEFAULT_CONTROL_DT)")
    ach.add_argument("--out", type=Path, default=None, metavar="FILE.json",
                     help="write the result here (default: print only)")
    return ap


def _load_plant(path):
    """The plant part of a parameter file; its controller tables are validated too."""
    from hpea_analysis.control.config import load_config

    return load_config(path).params


def _dispatch(spec: str, args) -> int:
    """Import ``module:function`` and call it with ``args`` (the subcommand's code is imported
    only when it runs). A subcommand whose module is not in this installation is one line,
    exit 1; a missing module it imports is not caught here."""
    mod, fn = spec.split(":")
    try:
        module = importlib.import_module(mod)
    except ModuleNotFoundError as exc:
        if exc.name is None or not (mod == exc.name or mod.startswith(exc.name + ".")):
            raise
        print(f"hpea: error: `hpea {args.command}` needs {mod}, which this installation does not have",
              file=sys.stderr)
        return 1
    return int(getattr(module, fn)(args) or 0)


def cmd_limit(args) -> int:
    """``hpea limit``: :func:`hpea_analysis.analysis.limits.cli_limit`, its ``--tightenings``
    checked first against the module's ``TIGHTENINGS`` (an unknown name: exit 2)."""
    if args.tightenings:
        try:
            from hpea_analysis.analysis import limits
        except ModuleNotFoundError:
            limits = None  # _dispatch says which module is missing, in one line
        known = getattr(limits, "TIGHTENINGS", None)
        unknown = [t for t in args.tightenings if known is not None and t not in known]
        if unknown:
            raise ParameterError(f"--tightenings: unknown {unknown[0]!r}; expected some of "
                                 f"{', '.join(known)} or 'none'")
    return _dispatch("hpea_analysis.analysis.limits:cli_limit", args)


def cmd_achievable(args) -> int:
    """``hpea achievable``: :func:`hpea_analysis.analysis.achievable.cli_achievable`, its
    ``--control-dt`` checked first (finite and positive, else exit 2)."""
    dt = args.control_dt
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise ParameterError(f"--control-dt must be a finite period > 0 s, got {dt}")
    return _dispatch("hpea_analysis.analysis.achievable:cli_achievable", args)


def cmd_report(args) -> int:
    from hpea_analysis.report import Progress, ReportContext, build_report, write_report

    from hpea_analysis.control.config import load_config
    from hpea_analysis.files import check_output_dir
    from hpea_analysis.report.context import changed_settings

    config = load_config(args.params)  # the plant and every controller table, validated
    params = config.params
    check_output_dir(args.out, "--out")
    if args.scenario is not None:
        # validate before any simulation (no partial output)
        from hpea_analysis.sim.scenarios import load_scenario

        load_scenario(args.scenario)
    ctx = ReportContext(params=params, scenario_path=args.scenario, params_path=args.params,
                        progress=Progress(args.progress), quick=args.quick, previous_dir=args.out,
                        settings=changed_settings(config))
    from hpea_analysis.report.cache import cached_report

    sections, _ = cached_report(ctx, args.out, build_report, use_cache=args.cache)
    index = write_report(sections, args.out)
    print(f"report written: {index.resolve()}")
    return 0


def cmd_params(args) -> int:
    """``hpea params``: validate a parameter file; print the plant table, then each
    controller's settings table ``[name]``."""
    from hpea_analysis.control.config import load_config
    from hpea_analysis.control.settings import settings_table
    from hpea_analysis.params import param_table

    config = load_config(args.params)

    def show(rows):
        print(f"{'name':<18} {'value':<32} {'unit':<18} {'source':<16} description")
        for row in rows:
            print(f"{row['name']:<18} {str(row['value']):<32} {row['unit']:<18} {row['source']:<16} "
                  f"{row['description']}")

    show(param_table(config.params))
    for name, settings in config.settings.items():
        print(f"\n[{name}]")
        show(settings_table(settings))
    return 0


def shipped_scenarios() -> list[Path]:
    """The scenario files shipped with the package (``hpea_analysis/data/scenarios/*.toml``)."""
    from importlib import resources

    folder = resources.files("hpea_analysis") / "data" / "scenarios"
    return sorted(Path(str(f)) for f in folder.iterdir() if f.name.endswith(".toml"))


def _segment_text(seg) -> str:
    what = {"hold": "hold", "step": f"step to {seg.to * 1e3:g} mm",
            "sine": f"sine {seg.amplitude * 1e3:g} mm at {seg.frequency:g} Hz"}[seg.kind]
    return f"{seg.duration:g} s {what}" + (f" ({seg.label})" if seg.label else "")


def cmd_scenarios(args) -> int:
    """``hpea scenarios``: each shipped scenario file, its description and its segments."""
    from hpea_analysis.sim.scenarios import load_scenario

    for path in shipped_scenarios():
        sc = load_scenario(path)
        total = sum(seg.duration for seg in sc.segments)
        print(f"{path.stem}: {sc.description or sc.name} ({len(sc.segments)} segments, {total:g} s, "
              f"start {sc.start * 1e3:g} mm)")
        for k, seg in enumerate(sc.segments, 1):
            print(f"  {k:>2}. {_segment_text(seg)}")
        print(f"  file: {path}")
    return 0


class ProgressController:
    """A controller that counts its samples on a progress bar and otherwise is ``inner``.

    The closed loop sees ``inner``'s every attribute (command space, period, previous input,
    stats) through this wrapper and gets ``inner``'s commands unchanged, so a run with a bar
    gives the same results as one without. The bar (tqdm on stderr) appears only when the run
    takes longer than ``delay_s`` and is advanced every ``every`` samples; its refresh (at
    most every 0.5 s) runs inside a timed call, so timing-critical runs use ``--no-progress``.
    """

    def __init__(self, inner, total: int, enabled: bool, delay_s: float = 3.0, stream=None):
        from tqdm.auto import tqdm

        self._inner = inner
        self._every = max(1, total // 200)
        self._n = 0
        self._bar = tqdm(total=total, desc=f"simulate {getattr(inner, 'name', '')}", unit="sample",
                         file=stream or sys.stderr, disable=not enabled, delay=delay_s, mininterval=0.5,
                         leave=False, dynamic_ncols=True)

    def __getattr__(self, name):
        if name == "compiled_law":
            # a compiled whole run has no per-sample hook to count; hiding the law makes the loop
            # take its per-sample path, which gives bit-identical results (tests/test_compiled_loop.py)
            return None
        return getattr(self._inner, name)

    def reset(self) -> None:
        self._n = 0
        self._inner.reset()

    def step(self, obs):
        cmd = self._inner.step(obs)
        self._n += 1
        if self._n % self._every == 0:
            self._bar.update(self._every)
        return cmd

    def close(self) -> None:
        self._bar.close()


def _progress_enabled(flag) -> bool:
    if flag is not None:
        return bool(flag)
    import os

    return sys.stderr.isatty() and not os.environ.get("CI")


def _check_out(path: Path, what: str):
    from hpea_analysis.files import check_output_file

    check_output_file(path, what)


#: Fewest recorded plant steps for which :func:`hpea_analysis.analysis.metrics.summary` is
#: defined (a run the plant ends in its first step records none).
_MIN_STEPS_FOR_METRICS = 1


def cmd_simulate(args: argparse.Namespace) -> int:
    """``hpea simulate``: validate every input, run one closed loop, write result.json (+ CSV).

    All inputs (parameters, scenario or reference, output paths, the run's size against
    :mod:`hpea_analysis.sim.limits`, the reference's bandwidth against the controller's
    Nyquist frequency) are validated before the run; an invalid one raises an
    :class:`HPEAInputError` (exit 2) and nothing is written. A horizon whose QP is not expected
    to fit in T_s is a warning on stderr (the run counts its ``budget_overruns``). A run the
    plant ends (diverging or non-finite state) writes its partial result and ends with one line
    ``hpea: error: ...`` giving the recorded abort reason, exit 1.
    """
    from hpea_analysis.analysis.metrics import summary, timing_counts
    from hpea_analysis.analysis.prediction import check_settings_model
    from hpea_analysis.control.registry import build
    from hpea_analysis.control.config import load_config
    from hpea_analysis.control.warmup import warm_up
    from hpea_analysis.files import AtomicGroup, OutputPathError
    from hpea_analysis.model.plant import Plant
    from hpea_analysis.params import params_hash
    from hpea_analysis.sim.loop import SimOptions, check_in_stroke, simulate
    from hpea_analysis.sim.result import write_timeseries_csv
    from hpea_analysis.sim.limits import check_run
    from hpea_analysis.sim.scenarios import (as_reference, check_bandwidth, load_reference_csv,
                                             load_scenario, paper_scenario)

    config = load_config(getattr(args, "params", None))
    params = config.params
    requirements = noise = None
    if getattr(args, "requirements", None) is not None:
        from hpea_analysis.analysis.requirements import load_requirements

        requirements = load_requirements(args.requirements)
    if getattr(args, "noise", None) is not None:
        from hpea_analysis.study.falsify_run import load_noise

        noise = load_noise(args.noise)
    if getattr(args, "reference", None) is not None:
        source = load_reference_csv(args.reference)
    elif getattr(args, "scenario", None) is not None:
        source = load_scenario(args.scenario)
    else:
        source = paper_scenario()
    _check_out(args.out, "--out")
    timeseries = getattr(args, "timeseries", None)
    if timeseries is not None:
        _check_out(timeseries, "--timeseries")
        if Path(timeseries).resolve() == Path(args.out).resolve():
            raise OutputPathError(f"--out and --timeseries name the same file {str(args.out)!r}")
    settings = config.settings.get(args.controller)
    for flag, field, allowed in (("solver", "backend", BACKENDS), ("formulation", "formulation", FORMULATIONS)):
        value = getattr(args, flag, None)
        if value is None:
            continue
        if value not in allowed:
            raise ParameterError(f"--{flag} {value!r}: must be one of {list(allowed)}")
        if not hasattr(settings, field):
            raise ParameterError(f"--{flag} {value}: controller {args.controller!r} solves no QP")
        settings = settings.replace(**{field: value})
    where = str(getattr(args, "reference", None) or getattr(args, "scenario", None) or "paper scenario")
    if settings is not None:  # sizes bounded before any work (the reference is not sampled yet)
        _, warnings = check_run(source.duration, params.dt_plant, settings, args.controller,
                                timeseries is not None, where)
        check_settings_model(settings, params)
    ref = as_reference(source, params.dt_plant)
    check_in_stroke(ref, params)
    controller = build(args.controller, params, settings)
    if noise is not None:  # the controller sees noisy measurements (hpea_analysis.study.noise)
        from hpea_analysis.study.noise import with_noise

        controller = with_noise(controller, noise[0], noise[1], params)
    if settings is None:
        _, warnings = check_run(ref.duration, params.dt_plant, controller, args.controller,
                                timeseries is not None, where)
    check_bandwidth(source, controller.Ts, f"{args.controller} controller")
    for w in warnings:
        print(f"hpea: warning: {w}", file=sys.stderr)
    warm = warm_up(args.controller, params, settings)  # throw-away objects: compile before the timed loop
    if getattr(controller, "compiled_law", None) is not None:
        # the whole run is one compiled call (the linear controller: ~250x real time); no bar
        result = simulate(Plant(params), controller, ref, SimOptions())
    else:
        n_ctrl = max(1, int(round(controller.Ts / params.dt_plant)))
        wrapped = ProgressController(controller, (ref.n_samples - 1 + n_ctrl - 1) // n_ctrl,
                                     _progress_enabled(getattr(args, "progress", None)))
        try:
            result = simulate(Plant(params), wrapped, ref, SimOptions())
        finally:
            wrapped.close()
    if result.n_steps >= _MIN_STEPS_FOR_METRICS:
        out = summary(result)
        out.update(timing_counts(result))
    else:  # aborted in its first plant step: no metric is defined, the abort is the result
        out = {"controller": result.controller, "completed": result.completed,
               "abort_reason": result.abort_reason, "n_steps": result.n_steps}
    if requirements is not None and result.n_steps >= _MIN_STEPS_FOR_METRICS:
        from hpea_analysis.analysis.requirements import robustness

        out["robustness"] = robustness(result, requirements)
        for name, value in out["robustness"].items():
            req = requirements[name]
            print(f"{result.controller}: requirement {name} ({req.kind}): robustness {value:.6g} {req.unit}"
                  + (" (violated)" if value < 0 else ""))
    out["warm_up"] = warm.to_json()
    out["params_hash"] = params_hash(params)
    out["reference"] = ref.source
    with AtomicGroup() as group:  # result and timeseries: both new or both old
        group.write_json(args.out, out)
        if getattr(args, "timeseries", None) is not None:
            write_timeseries_csv(result, args.timeseries, group)
    if not result.completed:
        reason = re.sub(r"np\.float64\(([^()]*)\)", r"\1", result.abort_reason)
        print(f"hpea: error: {result.controller}: run aborted at {reason} (partial result "
              f"written to {args.out})", file=sys.stderr)
        return 1
    print(f"{result.controller}: RMSE {out['rmse_mm']:.2f} mm, mean|F_p| {out['mean_abs_fp_N']:.2f} N, "
          f"mean|F_e| {out['mean_abs_fe_N']:.2f} N, calc avg {out['calc_avg_ms']:.4f} ms, "
          f"max {out['calc_max_ms']:.4f} ms (first call {out['calc_first_ms']:.4f} ms, max of the "
          f"rest {out['calc_max_warm_ms']:.4f} ms) -> {args.out}")
    return 0


COMMANDS = {
    "report": cmd_report,
    "params": cmd_params,
    "scenarios": cmd_scenarios,
    "audit": "hpea_analysis.analysis.appendix_a:cli_audit",
    "simulate": "hpea_analysis.cli:cmd_simulate",
    "verify": "hpea_analysis.verification:cli_verify",
    "bench": "hpea_analysis.bench.command:cli_bench",
    "identify": "hpea_analysis.analysis.identified_files:cli_identify",
    "study": "hpea_analysis.study.command:cli_study",
    "tune": "hpea_analysis.study.tune:cli_tune",
    "falsify": "hpea_analysis.study.falsify:cli_falsify",
    "recertify": "hpea_analysis.study.recertify:cli_recertify",
    "limit": cmd_limit,  # -> hpea_analysis.analysis.limits:cli_limit
    "achievable": cmd_achievable,  # -> hpea_analysis.analysis.achievable:cli_achievable
}


#: Exit status of an IO error while writing (sysexits ``EX_IOERR``).
EXIT_IOERR = 74
#: Exit status after Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130
#: Exit status when stdout's reader closed the pipe (128 + SIGPIPE, as a shell reports it).
EXIT_BROKEN_PIPE = 141


def _io_message(exc: OSError) -> str:
    """One line for an IO error, naming the path (and the second path of a rename)."""
    what = exc.strerror or str(exc)
    if exc.filename is None:
        return f"IO error: {what}"
    where = str(exc.filename) + (f" -> {exc.filename2}" if exc.filename2 else "")
    return f"IO error on {where!r}: {what}"


def _interrupted(own_process: bool) -> int:
    """After Ctrl-C: the one line, exit status 130. When this process is the ``hpea`` command, a
    second Ctrl-C from here to the exit (atexit handlers, a cluster's shutdown) ends it at once
    as SIGINT does by default, with no "Exception ignored" traceback."""
    if own_process:
        try:
            signal.signal(signal.SIGINT, signal.SIG_DFL)
        except ValueError:  # not the main thread: leave SIGINT as it is
            pass
    print("hpea: interrupted (no partial file written)", file=sys.stderr)
    return EXIT_INTERRUPTED


@functools.lru_cache(maxsize=1)
def _parser() -> argparse.ArgumentParser:
    """:func:`build_parser`, built once per process: argparse looks up a translation for every
    option it adds, and V21 runs the command in-process for each of its ~700 mutations."""
    return build_parser()


def _run(argv) -> int:
    args = _parser().parse_args(argv)
    target = COMMANDS[args.command]
    try:
        return target(args) if callable(target) else _dispatch(target, args)
    except HPEAInputError as exc:
        print(f"hpea: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `hpea scenarios | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # the one place IO errors become a message
        print(f"hpea: error: {_io_message(exc)}", file=sys.stderr)
        return EXIT_IOERR


def main(argv=None) -> int:
    """The ``hpea`` command (``argv`` None: this process's arguments).

    Ctrl-C is caught around everything (parsing, the lazy import of the subcommand's code, which
    raises KeyboardInterrupt from inside an import, the run, an error's message): one line,
    exit status 130.
    """
    try:
        return _run(argv)
    except KeyboardInterrupt:
        return _interrupted(own_process=argv is None)


if __name__ == "__main__":
    sys.exit(main())
