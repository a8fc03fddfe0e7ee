"""``python -m beadcol``: the command line."""
import sys

from beadcol.fitting.cli import main

sys.exit(main())
