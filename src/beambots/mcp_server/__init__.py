"""``beambots mcp``: a Model Context Protocol server on stdio for the running robots.

Layout: ``_tools`` holds what each tool does (plain functions over the operator
sockets, caller ``mcp``); ``_server`` offers them with the official ``mcp`` SDK and
registers the sub-command. ``arm`` is offered only with ``--allow-arm``; force-disarm
never is. Needs the ``mcp`` extra (``pip install beambots[mcp]``).
"""

from ._server import add_parser as add_parser
from ._server import build_server as build_server
from ._server import run as run
from ._tools import Tools as Tools

__all__ = ["add_parser", "build_server", "run", "Tools"]
