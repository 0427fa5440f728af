"""``hpea study STUDY.toml --out DIR [--scheduler ADDRESS] [--workers N]``."""

from __future__ import annotations

import sys

from hpea_analysis.files import check_output_dir
from hpea_analysis.params import ParameterError
from hpea_analysis.study.cluster import EXIT_CLUSTER, ClusterError, parse_scheduler_address
from hpea_analysis.study.engine import run_study
from hpea_analysis.study.spec import load_study

__all__ = ["cli_study", "check_cluster_args", "run_cluster_command"]


def check_cluster_args(args) -> None:
    """The checks ``hpea study`` and ``hpea tune`` share, before anything is read or run: the
    output folder (a file, or a folder that cannot be written: exit 2), ``--workers`` and the
    ``--scheduler`` address (parsed at once: exit 2)."""
    check_output_dir(args.out, "--out")
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers {args.workers}: must be >= 1")
    if args.scheduler is not None and args.workers is not None:
        raise ParameterError("--workers applies to the embedded cluster, not with --scheduler")
    if args.scheduler is not None:
        parse_scheduler_address(args.scheduler)


def run_cluster_command(args, source, load, run, report, failed, **options) -> int:
    """The frame of ``hpea study``, ``hpea tune`` and ``hpea falsify``: the shared checks
    (:func:`check_cluster_args`), ``load(source)`` (exit 2 on a bad field, nothing run),
    ``run(spec, args.out, scheduler=, workers=, progress=, **options)``, then the line
    ``report(spec, outcome)``; exit :data:`EXIT_CLUSTER` (one line) when the Dask cluster is
    unreachable, has no worker or is lost, 1 when ``failed(outcome)``, else 0."""
    check_cluster_args(args)
    spec = load(source)
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    try:
        outcome = run(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                      progress=progress, **options)
    except ClusterError as exc:
        print(f"hpea: error: {exc}", file=sys.stderr)
        return EXIT_CLUSTER
    print(report(spec, outcome))
    return 1 if failed(outcome) else 0


def cli_study(args) -> int:
    """Validate the study file (exit 2 on a bad field, nothing run), run the missing runs, print
    the outcome; exit 1 when a run was lost or failed, :data:`EXIT_CLUSTER` (one line) when the
    Dask cluster is unreachable, has no worker or is lost, else 0."""
    if args.batch < 1:
        raise ParameterError(f"--batch {args.batch}: must be >= 1")
    return run_cluster_command(
        args, args.study, load_study, run_study,
        lambda spec, o: (f"study {spec.name}: {o.planned} runs planned, {o.already_stored} already "
                         f"stored, {o.computed} computed{_rate(o)}, {o.lost_retried} lost to dead "
                         f"workers and retried, {o.task_errors} task errors, {o.run_errors} runs "
                         f"with an error, {o.incomplete} incomplete -> {args.out}"),
        lambda o: o.task_errors or o.run_errors, batch=args.batch)


def _rate(o) -> str:
    """" (R runs/s on W worker(s))", or nothing when no run was computed (no rate exists)."""
    if not o.computed:
        return ""
    return f" ({o.runs_per_s:.2f} runs/s on {o.workers} worker{'s' if o.workers != 1 else ''})"
