"""Entry point of the demo's robot process (started by ``beambots demo``)."""

import sys

from ._robot import serve

if __name__ == "__main__":
    sys.exit(serve(sys.argv[1:]))
