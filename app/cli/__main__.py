"""``python -m app.cli``: the ``rehab`` command line."""

import sys

from app.cli import main

if __name__ == "__main__":  # runner processes re-import the main module: it must not run again there
    sys.exit(main())
