"""Plant steps per second on one core (issue 14 goal: >= 1,000,000 RK4 steps/s; issue 2 asked 100,000).

Run: .venv/bin/python benchmarks/plant_throughput.py [--steps N] [--repeats R]
Prints the median over R runs and the real-time factor at the paper's 0.5 ms step.
"""

import argparse
import json

from hpea_analysis.bench.throughput import plant_throughput
from hpea_analysis.params import TABLE1

GOAL_STEPS_PER_S = 1_000_000  # issue 14, "Goals": plant >= 1,000,000 RK4 steps/s on one core


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    r = plant_throughput(TABLE1, steps=args.steps, repeats=args.repeats)
    verdict = "MET" if r["steps_per_s"] >= GOAL_STEPS_PER_S else "NOT MET"
    r["goal_steps_per_s"] = GOAL_STEPS_PER_S
    r["verdict"] = verdict
    print(json.dumps(r, indent=2))
    print(f"plant: {r['steps_per_s']:,.0f} steps/s (goal {GOAL_STEPS_PER_S:,}): {verdict}; "
          f"real-time factor {r['realtime_factor']:,.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
