"""The test suite. Subfolders with an ``__init__`` are packages, so their helper modules
are imported relatively (``from .helpers import x``) and need no globally unique name."""
