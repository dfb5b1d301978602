"""The live operator console: ``beambots console`` serves a web page for every running robot.

Layout:

* ``_hub`` — the live model: finds robot processes through their operator sockets,
  long-polls their transitions and hardware errors, sends the page's requests (as the
  caller ``console``, so the journal says who asked);
* ``_security`` — the one-time token, sessions, CSRF and origin checks;
* ``_app`` — the Starlette application (page, JSON API, server-sent events);
* ``_cli`` — the ``console`` sub-command (binding, the printed URL, TLS / password rules);
* ``static/`` — the page, its script and its style, served by the console itself (no
  build step, nothing fetched from elsewhere: robot cells are often offline).

Needs the ``console`` extra (``pip install beambots[console]``).
"""

from ._cli import add_parser as add_parser
from ._cli import run as run

__all__ = ["add_parser", "run"]
