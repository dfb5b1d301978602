"""``python -m beambots.specdiff OLD NEW``: the same as ``beambots spec-diff``."""

import sys

from ._cli import main

sys.exit(main())
