"""``python -m beambots.guardian``: run the guardian (see :func:`beambots.guardian.main`)."""

import sys

from ._server import main

sys.exit(main(sys.argv[1:]))
