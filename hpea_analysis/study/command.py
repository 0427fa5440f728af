"""``hpea study STUDY.toml --out DIR [--scheduler ADDRESS] [--workers N]``."""

from __future__ import annotations

import sys

from hpea_analysis.params import ParameterError
from hpea_analysis.study.engine import run_study
from hpea_analysis.study.spec import load_study

__all__ = ["cli_study"]


def cli_study(args) -> int:
    """Validate the study file (exit 2 on a bad field, nothing run), run the missing runs, print
    the outcome; exit 1 when a run was lost or failed, else 0."""
    spec = load_study(args.study)
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers {args.workers}: must be >= 1")
    if args.batch < 1:
        raise ParameterError(f"--batch {args.batch}: must be >= 1")
    if args.scheduler is not None and args.workers is not None:
        raise ParameterError("--workers applies to the embedded cluster, not with --scheduler")
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    o = run_study(spec, args.out, scheduler=args.scheduler, workers=args.workers, batch=args.batch,
                  progress=progress)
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
