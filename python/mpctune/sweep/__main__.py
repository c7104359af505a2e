"""``python -m mpctune.sweep``: see :mod:`mpctune.sweep.cli`."""

import sys

from mpctune.sweep.cli import main

if __name__ == "__main__":
    sys.exit(main())
