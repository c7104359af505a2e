"""``python -m mpctune`` — see :mod:`mpctune.cli`."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m mpctune"))
