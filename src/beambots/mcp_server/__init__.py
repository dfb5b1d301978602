"""``beambots mcp``: a Model Context Protocol server on stdio for the running robots.

Layout: ``_tools`` holds what each tool does (plain functions over the operator
sockets, caller ``mcp``); ``_server`` offers them with the official ``mcp`` SDK;
``_cli`` registers the sub-command and imports the SDK only when it runs. ``arm`` is
offered only with ``--allow-arm``; force-disarm never is. Needs the ``mcp`` extra
(``pip install beambots[mcp]``).
"""

from ._cli import add_parser as add_parser
from ._cli import run as run
from ._tools import Tools as Tools

__all__ = ["add_parser", "run", "Tools"]
