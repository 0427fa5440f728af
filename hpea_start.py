"""The ``hpea`` console script's first code, outside the package so that it runs before it.

Importing :mod:`hpea_analysis.cli` runs the package's ``__init__`` and the CLI's imports; a
Ctrl-C meanwhile raised ``KeyboardInterrupt`` in the script pip generates, before
:func:`hpea_analysis.cli.main` could catch it (a traceback, exit -2). Here the import is caught
too: one line, exit 130. Only the interpreter's own start-up comes before this module.
"""

import sys

#: The line and the exit status of :func:`hpea_analysis.cli.main` after Ctrl-C (copied: the
#: point of this module is not to import the package before the ``try``).
INTERRUPTED = "hpea: interrupted (no partial file written)"
EXIT_INTERRUPTED = 130


def main(argv=None) -> int:
    """Import the command line and run it on ``argv`` (None: this process's arguments, as
    :func:`hpea_analysis.cli.main`); Ctrl-C during the import is one line and 130."""
    try:
        from hpea_analysis.cli import main as hpea_main
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return EXIT_INTERRUPTED
    return hpea_main(argv)


if __name__ == "__main__":
    sys.exit(main())
