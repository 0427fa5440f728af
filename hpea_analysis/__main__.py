"""``python -m hpea_analysis``: the ``hpea`` command line (:func:`hpea_analysis.cli.main`)."""

import sys

from hpea_analysis.cli import main

if __name__ == "__main__":
    sys.exit(main())
