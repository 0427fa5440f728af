"""`make bench`: the benchmark of issue 7, the same as `hpea bench` (options and exit status in
:mod:`hpea_analysis.bench.command`).

Run: .venv/bin/python benchmarks/run.py [--out reports/bench.json] [--samples N] ...
"""

import sys

from hpea_analysis.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
