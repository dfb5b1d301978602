"""Generator for ``src/beambots/_generated/`` (installed as ``beambots_generator``).

Spec pipeline: ``beambots.spec`` loads ``spec/safety.toml`` into a neutral model;
``proofs/`` checks it; this package renders it with jinja2 (``templates/*.j2``) into
the table-driven machine, its python-statemachine oracle, the docs' Markdown table,
a Mermaid diagram and an SCXML document. ``python -m beambots_generator [--check]``
is the command line; ``make generate`` and ``make verify`` call it.

Layout: ``_render`` (jinja2 environment, identifier checks, :func:`render_all`),
``_write`` (atomic writes, :func:`write_all`, :func:`check_drift`), ``__main__``.
"""

from ._render import FILES as FILES
from ._render import render_all as render_all
from ._render import spec_label as spec_label
from ._write import DEFAULT_OUT as DEFAULT_OUT
from ._write import DEFAULT_SPEC as DEFAULT_SPEC
from ._write import Drift as Drift
from ._write import check_drift as check_drift
from ._write import write_all as write_all

__all__ = ["FILES", "render_all", "spec_label", "DEFAULT_OUT", "DEFAULT_SPEC", "Drift",
           "check_drift", "write_all"]
