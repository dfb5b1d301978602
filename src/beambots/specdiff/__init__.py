"""``beambots spec-diff OLD NEW``: what a change to the safety spec does, for a reviewer.

A text diff of ``spec/safety.toml`` shows edited lines; this shows edited *behaviour*:
states, events, every (state, event) outcome, admission, invariants, and each proof
obligation's status on both sides (an obligation that held and now fails is the
headline, with the counterexample trace of the new side). See ``docs/spec-diff.md``.

Pipeline (parse → model → validate → render): :func:`load_side` turns an
argument into a :class:`Side` (a :class:`~beambots.spec.Spec` or a robot
definition); :func:`diff_specs` / :func:`diff_robots` compare the models into
:class:`Change` rows; :func:`compare_obligations` pairs the proofs' results;
:func:`render_markdown` / :func:`render_json` / :func:`render_mermaid` print them.

How a side argument is read (first rule that applies wins):

1. a path that exists on disk is a spec file, even if it contains a colon;
2. ``MODULE:CLASS`` where both halves are dotted Python identifiers (so no ``/`` and
   no ``.toml``) and ``MODULE`` imports is a robot definition (``CLASS.definition``);
   the current folder is put on ``sys.path`` for the import, as ``python -m`` does;
3. any other ``REV:PATH`` is ``git cat-file blob REV:PATH`` run in the current
   folder (``PATH`` is from the repository root, or ``./``-relative; an empty ``REV``
   means the index, as in git);
4. anything else is an error naming the argument (exit status 2).

Exit status of :func:`main`: 0 when nothing changed semantically, 1 when a change needs
review (weakening edits are named in the headline) or an obligation regressed, 2 on bad
input (malformed TOML, unknown revision or path, unimportable module).
"""


from ._cli import add_parser as add_parser
from ._cli import main as main
from ._cli import run as run
from ._diff import Change as Change
from ._diff import describe_outcome as describe_outcome
from ._diff import diff_robots as diff_robots
from ._diff import diff_specs as diff_specs
from ._obligations import MutationSummary as MutationSummary
from ._obligations import ObligationDelta as ObligationDelta
from ._obligations import ObligationStatus as ObligationStatus
from ._obligations import SpecDiff as SpecDiff
from ._obligations import compare_obligations as compare_obligations
from ._obligations import spec_diff as spec_diff
from ._render import JSON_FORMAT as JSON_FORMAT
from ._render import render_json as render_json
from ._render import render_markdown as render_markdown
from ._render import render_mermaid as render_mermaid
from ._sides import Side as Side
from ._sides import SpecDiffError as SpecDiffError
from ._sides import load_side as load_side
from ._sides import looks_like_robot as looks_like_robot

__all__ = [
    "JSON_FORMAT", "SpecDiffError", "Side", "Change", "ObligationStatus", "ObligationDelta",
    "MutationSummary", "SpecDiff", "load_side", "diff_specs", "diff_robots", "compare_obligations",
    "spec_diff", "describe_outcome", "render_markdown", "render_json", "render_mermaid", "run", "add_parser",
    "main",
]
