"""A study's planning cost per case: the reference plan against the fast plan, interleaved.

Run: .venv/bin/python benchmarks/plan_per_case.py [--study studies/monte_carlo.toml]
     [--cases N] [--rounds R]
Each round plans the same N cases with :func:`hpea_analysis.study.plan.plan` and then with
:func:`hpea_analysis.study.planning.fast_plan` (same runs, same keys); prints each round's ms per
case and the median ratio, so a machine's drift between rounds cancels.
"""

import argparse
import json
import statistics
import time
import tomllib
from pathlib import Path

from hpea_analysis.study.plan import plan
from hpea_analysis.study.planning import fast_plan
from hpea_analysis.study.spec import study_from_mapping


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--study", type=Path, default=Path("studies/monte_carlo.toml"))
    ap.add_argument("--cases", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    doc = tomllib.loads(args.study.read_text(encoding="utf-8"))
    doc["runs"] = args.cases
    spec = study_from_mapping(doc, args.study)
    rounds = []
    for _ in range(args.rounds):
        row = {}
        for name, fn in (("plan", plan), ("fast_plan", fast_plan)):
            t = time.perf_counter()
            runs = fn(spec)
            row[name] = 1e3 * (time.perf_counter() - t) / args.cases
            row[f"{name}_runs"] = len(runs)
        row["ratio"] = row["plan"] / row["fast_plan"]
        rounds.append(row)
        print(f"plan {row['plan']:.2f} ms/case, fast_plan {row['fast_plan']:.2f} ms/case "
              f"(x{row['ratio']:.1f})", flush=True)
    med = {k: statistics.median(r[k] for r in rounds) for k in ("plan", "fast_plan", "ratio")}
    print(json.dumps({"study": str(args.study), "cases": args.cases, "rounds": rounds,
                      "median": med}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
