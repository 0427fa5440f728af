"""``hpea study STUDY.toml --out DIR [--scheduler ADDRESS] [--workers N]``."""

from __future__ import annotations

import sys

from hpea_analysis.files import check_output_dir
from hpea_analysis.params import ParameterError
from hpea_analysis.study.cluster import EXIT_CLUSTER, ClusterError, parse_scheduler_address
from hpea_analysis.study.engine import run_study
from hpea_analysis.study.spec import load_study

__all__ = ["cli_study", "check_cluster_args"]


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


def cli_study(args) -> int:
    """Validate the study file (exit 2 on a bad field, nothing run), run the missing runs, print
    the outcome; exit 1 when a run was lost or failed, :data:`EXIT_CLUSTER` (one line) when the
    Dask cluster is unreachable, has no worker or is lost, else 0."""
    check_cluster_args(args)
    if args.batch < 1:
        raise ParameterError(f"--batch {args.batch}: must be >= 1")
    spec = load_study(args.study)
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    try:
        o = run_study(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                      batch=args.batch, progress=progress)
    except ClusterError as exc:
        print(f"hpea: error: {exc}", file=sys.stderr)
        return EXIT_CLUSTER
    print(f"study {spec.name}: {o.planned} runs planned, {o.already_stored} already stored, "
          f"{o.computed} computed{_rate(o)}, "
          f"{o.lost_retried} lost to dead workers and retried, {o.task_errors} task errors, "
          f"{o.run_errors} runs with an error, {o.incomplete} incomplete -> {args.out}")
    return 1 if (o.task_errors or o.run_errors) else 0


def _rate(o) -> str:
    """" (R runs/s on W worker(s))", or nothing when no run was computed (no rate exists)."""
    if not o.computed:
        return ""
    return f" ({o.runs_per_s:.2f} runs/s on {o.workers} worker{'s' if o.workers != 1 else ''})"
