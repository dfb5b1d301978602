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

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import json
import re
import subprocess
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import BeambotsError, SpecError
from .spec import Outcome, Spec, load_spec, loads_spec

__all__ = [
    "JSON_FORMAT", "SpecDiffError", "Side", "Change", "ObligationStatus", "ObligationDelta",
    "MutationSummary", "SpecDiff", "load_side", "diff_specs", "diff_robots", "compare_obligations",
    "spec_diff", "describe_outcome", "render_markdown", "render_json", "render_mermaid", "run", "add_parser",
    "main",
]

JSON_FORMAT = "beambots-spec-diff/1"
"""Value of the ``format`` key of :func:`render_json`; bumped on any incompatible change."""

DEFAULT_DEPTH = 12  # the temporal obligations' bound is at least 12 (docs/proofs.md)

_DOTTED = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*\Z")


class SpecDiffError(SpecError):
    """A side of ``spec-diff`` cannot be read (bad revision, missing path, unimportable module).

    A :class:`~beambots.errors.SpecError`, so every bad input maps to exit status 2.
    """


# -- sides ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Side:
    """One side of the diff.

    Attributes:
        arg: the argument as given on the command line.
        kind: ``"spec"`` or ``"robot"``.
        origin: ``"file"``, ``"git"`` or ``"module"``.
        label: how the side is named in output (the argument itself).
        spec: the loaded spec (``kind == "spec"``).
        robot: the robot's ``RobotDefinition`` (``kind == "robot"``).
        robot_class: the robot class (``kind == "robot"``).
    """

    arg: str
    kind: str
    origin: str
    label: str
    spec: Spec | None = None
    robot: Any = None
    robot_class: type | None = None

    @property
    def sha256(self) -> str | None:
        return self.spec.sha256 if self.spec is not None else None


def load_side(arg: str, *, cwd: str | Path | None = None) -> Side:
    """Read one side of the diff (the rules are in this module's docstring).

    Args:
        arg: a spec file path, ``REV:PATH`` or ``MODULE:CLASS``.
        cwd: folder that relative paths, git and module imports start from (default: the
            process's current folder).

    Returns:
        The loaded :class:`Side`.

    Raises:
        SpecError: the spec is malformed (the message names file, line and key).
        SpecDiffError: the argument names no file, no revision/path and no importable robot.
    """
    here = Path(cwd) if cwd is not None else Path.cwd()
    if not arg:
        raise SpecDiffError("empty argument: expected a spec file, REV:PATH or MODULE:CLASS", path="<arg>")
    on_disk = Path(arg) if Path(arg).is_absolute() else here / arg
    if on_disk.is_file():
        return Side(arg, "spec", "file", arg, spec=_load_file(on_disk, arg))
    if on_disk.exists():
        raise SpecDiffError("is a folder, not a spec file", path=arg)
    if ":" not in arg:
        raise SpecDiffError("no such file (nor REV:PATH, nor MODULE:CLASS)", path=arg)
    left, _, right = arg.partition(":")
    if looks_like_robot(arg):
        robot = _import_robot(left, right, here)
        if robot is not None:
            return robot
        # ``main:Foo`` whose module does not exist may still be a git path; git decides.
        try:
            return _load_git(arg, left, right, here)
        except SpecDiffError as exc:
            raise SpecDiffError(f"not an importable module (no module named {left!r}) and not a git "
                                f"REV:PATH either ({exc})", path=arg) from exc
    return _load_git(arg, left, right, here)


def _load_file(path: Path, label: str) -> Spec:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SpecDiffError(f"cannot read the file: {exc.strerror}", path=label) from exc
    # Errors and output name the side as the user typed it, not an absolute path.
    return loads_spec(data, source=label)


def looks_like_robot(arg: str) -> bool:
    """Whether ``arg`` has the form ``module:RobotClass`` (shared by ``verify`` and ``spec-diff``).

    Both halves are dotted Python names, with no ``/`` and no ``.toml``; a path that
    exists on disk is checked by the caller first and always wins.
    """
    module, sep, cls = arg.partition(":")
    return bool(sep) and "/" not in arg and not arg.endswith(".toml") \
        and bool(_DOTTED.match(module)) and bool(_DOTTED.match(cls))


def _import_robot(module: str, attr: str, here: Path) -> Side | None:
    """The robot ``module:attr`` names, or None when ``module`` (itself) is not importable."""
    arg = f"{module}:{attr}"
    added = str(here) not in sys.path
    if added:
        sys.path.insert(0, str(here))
    try:
        if importlib.util.find_spec(module.split(".")[0]) is None:
            return None
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and (module == exc.name or module.startswith(exc.name + ".")):
            return None
        raise SpecDiffError(f"module {module!r} failed to import: {exc}", path=arg) from exc
    except BeambotsError as exc:
        # A DefinitionError raised while the class is created: the robot is malformed.
        raise SpecDiffError(f"module {module!r} failed to import: {exc}", path=arg) from exc
    except Exception as exc:
        raise SpecDiffError(f"module {module!r} failed to import: {type(exc).__name__}: {exc}",
                            path=arg) from exc
    finally:
        if added:
            sys.path.remove(str(here))
    obj: Any = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise SpecDiffError(f"module {module!r} has no attribute {attr!r}", path=arg)
        obj = getattr(obj, part)
    definition = getattr(obj, "definition", None)
    from .robot import RobotDefinition

    if not isinstance(obj, type) or not isinstance(definition, RobotDefinition):
        raise SpecDiffError(f"{attr!r} is not a beambots.Robot subclass (it has no RobotDefinition "
                            "in .definition)", path=arg)
    return Side(arg, "robot", "module", arg, robot=definition, robot_class=obj)


def _git(args: Sequence[str], here: Path) -> subprocess.CompletedProcess[bytes]:
    try:
        return subprocess.run(["git", *args], cwd=here, capture_output=True, check=False)
    except FileNotFoundError as exc:
        raise SpecDiffError("git is not installed, so REV:PATH cannot be read", path="git") from exc


def _load_git(arg: str, rev: str, path: str, here: Path) -> Side:
    if not path:
        raise SpecDiffError(f"no path after the revision {rev!r} (expected REV:PATH)", path=arg)
    top = _git(["rev-parse", "--show-toplevel"], here)
    if top.returncode != 0:
        raise SpecDiffError(f"{here} is not inside a git repository, so revision {rev!r} and path "
                            f"{path!r} cannot be read", path=arg)
    if rev:
        known = _git(["rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"], here)
        if known.returncode != 0:
            raise SpecDiffError(f"unknown git revision {rev!r} (asked for path {path!r})", path=arg)
    blob = _git(["cat-file", "blob", f"{rev}:{path}"], here)
    if blob.returncode != 0:
        where = f"revision {rev!r}" if rev else "the git index"
        raise SpecDiffError(f"path {path!r} does not exist at {where} (or is not a file): "
                            f"{blob.stderr.decode(errors='replace').strip()}", path=arg)
    return Side(arg, "spec", "git", arg, spec=loads_spec(blob.stdout, source=arg))


# -- changes --------------------------------------------------------------------------

@dataclass(frozen=True)
class Change:
    """One semantic difference between the two sides.

    Attributes:
        kind: stable name, e.g. ``"transition_retargeted"`` (listed in docs/spec-diff.md).
        key: the TOML-style key path it concerns, e.g. ``"on.error.arm"``.
        old: the old side's value as text (None: absent on that side).
        new: the new side's value as text (None: absent on that side).
        state: the state concerned, when there is one.
        event: the event concerned, when there is one.
        semantic: False for documentation-only edits (doc strings, rationales).
        weakens: the edit is one a systematic mutant makes (a retarget, a transition
            turned into a rejection or back, a dropped or reordered action, a changed code,
            admission, kind, start state, restart rule or initial state, or a removal): it
            can make a robot less safe even while every obligation holds, so it is flagged
            for review in the headline.
        mutant: the id of the systematic mutant this edit is (``on.armed.disarm:-cancel_commands``),
            when it is exactly one.
    """

    kind: str
    key: str
    old: str | None = None
    new: str | None = None
    state: str | None = None
    event: str | None = None
    semantic: bool = True
    weakens: bool = False
    mutant: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "key": self.key, "old": self.old, "new": self.new,
                "state": self.state, "event": self.event, "semantic": self.semantic,
                "weakens": self.weakens, "mutant": self.mutant}

    def phrase(self) -> str:
        """The edit in a few words for the headline: ``on.error.arm: reject in_error became → armed``."""
        return f"{self.key}: {self.old or '(absent)'} became {self.new or '(absent)'}"


_KIND_TITLES = {
    "machine_name_changed": "machine renamed",
    "initial_changed": "initial state changed",
    "start_changed": "start state changed",
    "command_reject_changed": "command refusal code changed",
    "restart_changed": "restart rule changed",
    "state_added": "state added",
    "state_removed": "state removed",
    "state_kind_changed": "state kind changed",
    "admission_changed": "command admission changed",
    "event_added": "event added",
    "event_removed": "event removed",
    "event_kind_changed": "event kind changed",
    "transition_added": "transition added",
    "transition_removed": "transition removed",
    "rejection_added": "rejection added",
    "rejection_removed": "rejection removed",
    "transition_retargeted": "transition retargeted",
    "actions_changed": "actions changed",
    "rejection_code_changed": "rejection code changed",
    "rejection_to_transition": "rejection became a transition",
    "transition_to_rejection": "transition became a rejection",
    "invariant_added": "invariant added",
    "invariant_removed": "invariant removed",
    "doc_changed": "documentation edited",
    "robot_name_changed": "robot renamed",
    "command_added": "command added",
    "command_removed": "command removed",
    "command_changed": "command changed",
    "robot_state_added": "custom state added",
    "robot_state_removed": "custom state removed",
    "initial_state_changed": "initial operational state changed",
    "setting_changed": "setting changed",
    "category_limits_changed": "category limits changed",
    "component_added": "component added",
    "component_removed": "component removed",
    "component_changed": "component changed",
    "prearm_checks_changed": "pre-arm checks changed",
}


def describe_outcome(o: Outcome) -> str:
    """An outcome as one short phrase: ``→ armed [acknowledge]`` or ``reject in_error``."""
    if o.target is None:
        return f"reject {o.reject}"
    text = f"→ {o.target}" + (" (stays)" if o.is_self_loop else "")
    return text + (f" [{', '.join(o.actions)}]" if o.actions else "")


def diff_specs(old: Spec, new: Spec) -> list[Change]:
    """Every semantic (and documentation) difference from ``old`` to ``new``.

    File order, comments and whitespace are not differences. The order of the result is
    stable: machine, states, events, outcomes (new file order, then removed ones),
    invariants.
    """
    out: list[Change] = []
    if old.name != new.name:
        out.append(Change("machine_name_changed", "machine.name", old.name, new.name))
    if old.initial != new.initial:
        out.append(Change("initial_changed", "machine.initial", old.initial, new.initial, weakens=True,
                          mutant=f"machine.initial={new.initial}"))
    if old.doc != new.doc:
        out.append(Change("doc_changed", "machine.doc", old.doc, new.doc, semantic=False))

    old_states = {s.name: s for s in old.states}
    new_states = {s.name: s for s in new.states}
    for name in _union(old.state_names, new.state_names):
        a, b = old_states.get(name), new_states.get(name)
        key = f"states.{name}"
        if a is None:
            out.append(Change("state_added", key, None, _state_text(b), state=name))
        elif b is None:
            out.append(Change("state_removed", key, _state_text(a), None, state=name, weakens=True))
        else:
            if a.kind != b.kind:
                out.append(Change("state_kind_changed", f"{key}.kind", a.kind, b.kind, state=name, weakens=True,
                                  mutant=f"{key}.kind={b.kind}"))
            if a.admits_commands != b.admits_commands:
                out.append(Change("admission_changed", f"{key}.admits_commands", _admits(a.admits_commands),
                                  _admits(b.admits_commands), state=name, weakens=True,
                                  mutant=f"{key}.admits_commands={str(b.admits_commands).lower()}"))
            if a.command_reject != b.command_reject:
                out.append(Change("command_reject_changed", f"{key}.command_reject", a.command_reject,
                                  b.command_reject, state=name, weakens=True, mutant=f"{key}.command_reject:code"))
            if a.start != b.start:
                out.append(Change("start_changed", f"{key}.start", str(a.start).lower(), str(b.start).lower(),
                                  state=name, weakens=True, mutant=f"{key}.start={str(b.start).lower()}"))
            if a.restart_as != b.restart_as:
                out.append(Change("restart_changed", f"{key}.restart_as", a.restart_as, b.restart_as,
                                  state=name, weakens=True, mutant=f"{key}.restart_as={b.restart_as}"))
            if a.doc != b.doc:
                out.append(Change("doc_changed", f"{key}.doc", a.doc, b.doc, state=name, semantic=False))

    old_events = {e.name: e for e in old.events}
    new_events = {e.name: e for e in new.events}
    for name in _union(old.event_names, new.event_names):
        a, b = old_events.get(name), new_events.get(name)
        key = f"events.{name}"
        if a is None:
            out.append(Change("event_added", key, None, b.kind, event=name))
        elif b is None:
            out.append(Change("event_removed", key, a.kind, None, event=name, weakens=True))
        else:
            if a.kind != b.kind:
                out.append(Change("event_kind_changed", f"{key}.kind", a.kind, b.kind, event=name, weakens=True,
                                  mutant=f"{key}.kind={b.kind}"))
            if a.doc != b.doc:
                out.append(Change("doc_changed", f"{key}.doc", a.doc, b.doc, event=name, semantic=False))

    pairs = [(s, e) for s in new.state_names for e in new.event_names]
    pairs += [p for p in ((s, e) for s in old.state_names for e in old.event_names) if p not in new.outcomes]
    for s, e in pairs:
        out.extend(_diff_pair(s, e, old.outcomes.get((s, e)), new.outcomes.get((s, e))))

    old_inv = {i.name: i for i in old.invariants}
    new_inv = {i.name: i for i in new.invariants}
    for name in _union(list(old_inv), list(new_inv)):
        a, b = old_inv.get(name), new_inv.get(name)
        key = f"invariants.{name}"
        if a is None:
            out.append(Change("invariant_added", key, None, b.rationale))
        elif b is None:
            out.append(Change("invariant_removed", key, a.rationale, None))
        elif a.rationale != b.rationale:
            out.append(Change("doc_changed", key, a.rationale, b.rationale, semantic=False))
    return out


def _diff_pair(s: str, e: str, a: Outcome | None, b: Outcome | None) -> list[Change]:
    key = f"on.{s}.{e}"

    def change(kind: str, weakens: bool = True, mutant: str | None = None) -> Change:
        return Change(kind, key, describe_outcome(a) if a else None, describe_outcome(b) if b else None,
                      state=s, event=e, weakens=weakens, mutant=mutant)

    if a is None and b is None:
        return []
    if a is None:
        return [change("transition_added" if b.is_transition else "rejection_added", weakens=False)]
    if b is None:
        return [change("transition_removed" if a.is_transition else "rejection_removed")]
    if a.is_transition and b.is_transition:
        found = []
        retarget = a.target != b.target
        if retarget:
            found.append(change("transition_retargeted",
                                mutant=f"{key}:to={b.target}" if a.actions == b.actions else None))
        if a.actions != b.actions:
            found.append(_actions_change(key, s, e, a.actions, b.actions, alone=not retarget))
        return found
    if a.is_transition:
        return [change("transition_to_rejection", mutant=f"{key}:reject")]
    if b.is_transition:
        return [change("rejection_to_transition", mutant=f"{key}:to={b.target}" if not b.actions else None)]
    return [change("rejection_code_changed", mutant=f"{key}:code")] if a.reject != b.reject else []


def _actions_change(key: str, s: str, e: str, old: tuple[str, ...], new: tuple[str, ...], *,
                    alone: bool) -> Change:
    """An actions edit: weakening when it drops or reorders one (actions run in the order
    listed); adding one is a change to review but takes nothing away."""
    dropped = [x for x in old if x not in new]
    added = [x for x in new if x not in old]
    reordered = not dropped and not added
    mutant = None
    if alone and len(dropped) + len(added) == 1 and [x for x in old if x in new] == [x for x in new if x in old]:
        mutant = f"{key}:-{dropped[0]}" if dropped else f"{key}:+{added[0]}"
    elif alone and reordered:
        mutant = f"{key}:order={','.join(new)}"
    return Change("actions_changed", f"{key}.actions", _actions(old), _actions(new), state=s, event=e,
                  weakens=bool(dropped) or reordered or [x for x in old if x in new] != [x for x in new if x in old],
                  mutant=mutant)


def _state_text(s: Any) -> str:
    return f"{s.kind}, {_admits(s.admits_commands)}"


def _admits(flag: bool) -> str:
    return "admits commands" if flag else "admits no command"


def _actions(actions: Iterable[str]) -> str:
    return ", ".join(actions) or "(none)"


def _union(first: Iterable[str], second: Iterable[str]) -> list[str]:
    """Names of ``second`` in its order, then those only in ``first`` (removed last)."""
    second = list(second)
    return second + [n for n in first if n not in second]


def diff_robots(old: Any, new: Any) -> list[Change]:
    """Differences between two ``RobotDefinition`` objects.

    Compared: the robot's name, commands (handler, arm/disarm flags, ``allowed_states``,
    ``next_state``, timeout, category), custom states, settings, the initial operational
    state, category limits, component paths and classes, and pre-arm checks.
    """
    out: list[Change] = []
    if old.name != new.name:
        out.append(Change("robot_name_changed", "name", old.name, new.name))
    old_cmd = {c.name: c for c in old.commands}
    new_cmd = {c.name: c for c in new.commands}
    for name in _union(list(old_cmd), list(new_cmd)):
        a, b = old_cmd.get(name), new_cmd.get(name)
        key = f"commands.{name}"
        if a is None:
            out.append(Change("command_added", key, None, _command_text(b)))
        elif b is None:
            out.append(Change("command_removed", key, _command_text(a), None))
        else:
            fa, fb = _command_fields(a), _command_fields(b)
            for f in fa:
                if fa[f] != fb[f]:
                    out.append(Change("command_changed", f"{key}.{f}", fa[f], fb[f]))
    old_st = {s.name: s for s in old.states}
    new_st = {s.name: s for s in new.states}
    for name in _union(list(old_st), list(new_st)):
        a, b = old_st.get(name), new_st.get(name)
        if a is None:
            out.append(Change("robot_state_added", f"states.{name}", None, b.doc or name, state=name))
        elif b is None:
            out.append(Change("robot_state_removed", f"states.{name}", a.doc or name, None, state=name))
        elif a.doc != b.doc:
            out.append(Change("doc_changed", f"states.{name}.doc", a.doc, b.doc, state=name, semantic=False))
    if old.initial_state != new.initial_state:
        out.append(Change("initial_state_changed", "initial_state", old.initial_state, new.initial_state))
    for f in dataclasses.fields(new.settings):
        va, vb = getattr(old.settings, f.name), getattr(new.settings, f.name)
        if va != vb:
            out.append(Change("setting_changed", f"settings.{f.name}", repr(va), repr(vb)))
    if dict(old.category_limits) != dict(new.category_limits):
        out.append(Change("category_limits_changed", "category_limits", _mapping(old.category_limits),
                          _mapping(new.category_limits)))
    old_comp = {"/".join(c.path): _component_text(c.definition) for c in old.components}
    new_comp = {"/".join(c.path): _component_text(c.definition) for c in new.components}
    for path in _union(list(old_comp), list(new_comp)):
        a, b = old_comp.get(path), new_comp.get(path)
        if a != b:
            kind = "component_added" if a is None else "component_removed" if b is None else "component_changed"
            out.append(Change(kind, f"topology.{path}", a, b))
    pa = ", ".join(_qualname(c) for c in old.prearm_checks)
    pb = ", ".join(_qualname(c) for c in new.prearm_checks)
    if pa != pb:
        out.append(Change("prearm_checks_changed", "prearm_checks", pa or "(none)", pb or "(none)"))
    return out


def _component_text(d: Any) -> str:
    options = ", ".join(f"{k}={d.options[k]!r}" for k in sorted(d.options))
    return f"{d.kind} {_qualname(d.impl)}" + (f" ({options})" if options else "")


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _mapping(m: Any) -> str:
    return ", ".join(f"{k}={m[k]}" for k in sorted(m)) or "(none)"


def _command_fields(c: Any) -> dict[str, str]:
    return {
        "handler": _qualname(c.handler_cls),
        "arm": str(bool(c.is_arm)).lower(),
        "disarm": str(bool(c.is_disarm)).lower(),
        "allowed_states": ", ".join(c.allowed_states) or "(none)",
        "next_state": str(c.next_state) if c.next_state is not None else "(unchanged)",
        "timeout": repr(c.timeout),
        "category": c.category,
    }


def _command_text(c: Any) -> str:
    f = _command_fields(c)
    flags = [n for n in ("arm", "disarm") if f[n] == "true"]
    text = f"{f['handler'].rsplit('.', 1)[-1]} in {f['allowed_states']}"
    if c.next_state is not None:
        text += f" → {c.next_state}"
    return text + (f" ({', '.join(flags)} flagged)" if flags else "")


# -- obligations ----------------------------------------------------------------------

@dataclass(frozen=True)
class ObligationStatus:
    """One obligation's result on one side."""

    holds: bool
    message: str = ""
    trace: tuple[str, ...] = ()
    trace_text: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"holds": self.holds, "message": self.message, "trace": list(self.trace),
                "trace_text": self.trace_text}


@dataclass(frozen=True)
class ObligationDelta:
    """One obligation on both sides.

    Attributes:
        name: the obligation's name.
        old: its status on the old side (None: not checked there).
        new: its status on the new side (None: not checked there).
        status: ``"regressed"`` (held → fails), ``"improved"`` (fails → holds),
            ``"holds"`` / ``"fails"`` (same on both sides), ``"added"`` or ``"removed"``.
    """

    name: str
    old: ObligationStatus | None
    new: ObligationStatus | None

    @property
    def status(self) -> str:
        if self.old is None:
            return "added"
        if self.new is None:
            return "removed"
        if self.old.holds and not self.new.holds:
            return "regressed"
        if not self.old.holds and self.new.holds:
            return "improved"
        return "holds" if self.new.holds else "fails"

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status,
                "old": self.old.to_json() if self.old else None,
                "new": self.new.to_json() if self.new else None}


def _status(result: Any, fmt: Callable[[Sequence[str]], str]) -> ObligationStatus:
    trace = tuple(getattr(result, "trace", ()) or ())
    return ObligationStatus(bool(result.holds), str(getattr(result, "message", "") or ""), trace,
                            fmt(trace) if trace else "")


def compare_obligations(old: Sequence[Any] | None, new: Sequence[Any] | None) -> list[ObligationDelta]:
    """Pair two lists of obligation results (``.name``, ``.holds``, ``.message``, ``.trace``) by name.

    Order: the new side's order, then obligations only the old side had.
    """
    fmt = _trace_formatter()
    a = {r.name: _status(r, fmt) for r in old or ()}
    b = {r.name: _status(r, fmt) for r in new or ()}
    return [ObligationDelta(n, a.get(n), b.get(n)) for n in _union(list(a), list(b))]


def _trace_formatter() -> Callable[[Sequence[str]], str]:
    try:
        from beambots_proofs import format_trace
    except ImportError:
        return " ".join
    return format_trace


@dataclass(frozen=True)
class MutationSummary:
    """The mutation score of one side (``beambots_proofs.mutation_score``)."""

    killed: int
    total: int
    survivors: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {"killed": self.killed, "total": self.total, "survivors": list(self.survivors)}


# -- the whole diff -------------------------------------------------------------------

@dataclass(frozen=True)
class SpecDiff:
    """Everything ``spec-diff`` found.

    Attributes:
        old, new: the two sides.
        changes: semantic and documentation differences, old → new.
        obligations: every obligation on both sides.
        proofs_note: why obligations were not checked (empty when they were).
        mutation: ``(old, new)`` mutation scores, when asked for.
    """

    old: Side
    new: Side
    changes: list[Change]
    obligations: list[ObligationDelta]
    proofs_note: str = ""
    mutation: tuple[MutationSummary, MutationSummary] | None = None
    depth: int = DEFAULT_DEPTH

    @property
    def semantic_changes(self) -> list[Change]:
        return [c for c in self.changes if c.semantic]

    @property
    def regressed(self) -> list[ObligationDelta]:
        return [o for o in self.obligations if o.status == "regressed"]

    @property
    def improved(self) -> list[ObligationDelta]:
        return [o for o in self.obligations if o.status == "improved"]

    @property
    def failing(self) -> list[ObligationDelta]:
        """Obligations that fail on the new side without having regressed."""
        return [o for o in self.obligations if o.new is not None and not o.new.holds and o.status != "regressed"]

    @property
    def weakening(self) -> list[Change]:
        """Semantic edits a systematic mutant would make (see :attr:`Change.weakens`)."""
        return [c for c in self.changes if c.semantic and c.weakens]

    @property
    def verdict(self) -> str:
        """``"regressed"`` (an obligation that held fails now), ``"needs_review"`` (behaviour
        changed, every obligation that held still holds: a person must read the changes,
        weakening ones first) or ``"no_change"``."""
        if self.regressed:
            return "regressed"
        if self.semantic_changes:
            return "needs_review"
        return "no_change"

    @property
    def exit_status(self) -> int:
        """0 no semantic change; 1 a change that needs review, or a regression."""
        return 0 if self.verdict == "no_change" else 1

    @property
    def headline(self) -> str:
        regressed = self.regressed
        weak = self.weakening
        flagged = (f"{_n(len(weak), 'weakening edit')}: " + "; ".join(c.phrase() for c in weak[:3])
                   + ("; …" if len(weak) > 3 else "")) if weak else ""
        if regressed:
            names = ", ".join(o.name for o in regressed)
            return f"⚠ {_n(len(regressed), 'obligation')} regressed: {names}" + (f"; {flagged}" if flagged else "")
        semantic = self.semantic_changes
        docs = len(self.changes) - len(semantic)
        if not semantic and not any(o.status in ("improved", "added", "removed") for o in self.obligations):
            return "no semantic change" + (f" ({_n(docs, 'documentation edit')})" if docs else "")
        if weak:
            return f"⚠ needs review: {flagged}; " + self._proof_summary(_n(len(semantic), "change"))
        return "needs review: " + self._proof_summary(_n(len(semantic), "change"))

    def _proof_summary(self, head: str) -> str:
        if self.proofs_note:
            return f"{head}; obligations not checked ({self.proofs_note})"
        parts = []
        if self.improved:
            parts.append(f"{_n(len(self.improved), 'obligation')} now hold{'s' if len(self.improved) == 1 else ''}")
        if self.failing:
            parts.append(f"{_n(len(self.failing), 'obligation')} still fail{'s' if len(self.failing) == 1 else ''}")
        if not parts:
            return f"{head}, all obligations still hold"
        return f"{head}; " + "; ".join(parts)


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"


def spec_diff(old_arg: str, new_arg: str, *, depth: int = DEFAULT_DEPTH, mutation: bool = False,
              mutants: Sequence[Any] | None = None, cwd: str | Path | None = None) -> SpecDiff:
    """Load both sides, diff them and check every obligation on both.

    Args:
        old_arg: the old side (file, ``REV:PATH`` or ``MODULE:CLASS``).
        new_arg: the new side, same forms.
        depth: bounded model-checking depth of the temporal obligations.
        mutation: also compute the mutation score of both spec sides (slow: every obligation
            is proved once per mutant).
        mutants: the mutants to score with (default: ``beambots_proofs.MUTANTS``, the whole
            catalogue).
        cwd: folder paths, git and imports start from (default: the current folder).

    Raises:
        SpecError: a side is malformed or cannot be read (:class:`SpecDiffError`), or the
            two sides are of different kinds (a spec and a robot).
    """
    old = load_side(old_arg, cwd=cwd)
    new = load_side(new_arg, cwd=cwd)
    if old.kind != new.kind:
        raise SpecDiffError(f"cannot compare a {old.kind} ({old.arg}) with a {new.kind} ({new.arg}); "
                            "give two spec files/revisions or two MODULE:CLASS robots", path=new.arg)
    if old.kind == "spec":
        changes = diff_specs(old.spec, new.spec)
        results, note = _spec_obligations(old.spec, new.spec, depth)
    else:
        changes = diff_robots(old.robot, new.robot)
        results, note = _robot_obligations(old, new, depth, cwd)
    obligations = compare_obligations(*results) if results else []
    scores = None
    if mutation and old.kind == "spec" and not note:
        import beambots_proofs

        catalogue = beambots_proofs.MUTANTS if mutants is None else mutants
        old_score = _mutation(beambots_proofs.mutation_score(old.spec, mutants=catalogue, depth=depth))
        same = _semantics(old.spec) == _semantics(new.spec)
        new_score = old_score if same else _mutation(
            beambots_proofs.mutation_score(new.spec, mutants=catalogue, depth=depth))
        scores = (old_score, new_score)
    return SpecDiff(old, new, changes, obligations, note, scores, depth)


def _mutation(report: Any) -> MutationSummary:
    return MutationSummary(report.killed, report.total, tuple(report.survivors))


def _spec_obligations(old: Spec, new: Spec, depth: int) -> tuple[tuple[list[Any], list[Any]] | None, str]:
    try:
        import beambots_proofs
    except ImportError as exc:
        return None, f"beambots_proofs is not importable ({exc}); install beambots[dev]"
    old_results = beambots_proofs.check_all(old, depth=depth)
    # Semantically equal sides (say, only comments differ) are proved once.
    same = _semantics(old) == _semantics(new)
    new_results = old_results if same else beambots_proofs.check_all(new, depth=depth)
    return (old_results, new_results), ""


def _semantics(spec: Spec) -> tuple[Any, ...]:
    return (spec.name, spec.initial, frozenset(spec.states), frozenset(spec.events),
            frozenset(spec.outcomes.items()), frozenset(spec.invariants))


def _robot_obligations(old: Side, new: Side, depth: int,
                       cwd: str | Path | None) -> tuple[tuple[list[Any], list[Any]] | None, str]:
    """Robot-level obligation results of both sides, or why there are none.

    ``beambots_proofs.robot`` (robot definitions checked against the spec) is
    used when it offers ``check_robot(robot_class_or_definition, spec, depth=...)``; the
    spec is the working tree's ``spec/safety.toml`` found from ``cwd`` upwards.
    """
    if importlib.util.find_spec("beambots_proofs") is None:
        return None, "robot proofs not available: beambots_proofs is not installed"
    try:
        robot_proofs = importlib.import_module("beambots_proofs.robot")
    except ImportError as exc:
        return None, f"robot proofs not available: beambots_proofs.robot is not importable ({exc})"
    check = getattr(robot_proofs, "check_robot", None)
    if check is None:
        return None, "robot proofs not available: beambots_proofs.robot has no check_robot()"
    here = Path(cwd) if cwd is not None else Path.cwd()
    # The working tree's spec when there is one, else the spec beambots was built from
    # (the robot proofs' own rule, so verify and spec-diff check against the same file).
    spec_path = robot_proofs.find_spec(here)
    spec = load_spec(spec_path)
    return (check(old.robot, spec, depth=depth), check(new.robot, spec, depth=depth)), ""


# -- rendering ------------------------------------------------------------------------

def render_mermaid(spec: Spec, changes: Sequence[Change]) -> str:
    """A Mermaid ``stateDiagram-v2`` of ``spec`` with the changed edges marked.

    Same layout as the generated ``safety.mmd``; in addition an edge label starts with
    ``+`` when the transition is new (or was a rejection) and ``~`` when it was retargeted
    or its actions changed; transitions that went away or were retargeted are listed in a
    note on their source state (``- was: ...``); states are styled with ``classDef`` ``added`` / ``changed``.
    """
    marks: dict[tuple[str, str], str] = {}
    gone: dict[str, list[str]] = {}
    touched: set[str] = set()
    added_states: set[str] = set()
    for c in changes:
        if not c.semantic:
            continue
        if c.kind == "state_added":
            added_states.add(c.state)
        elif c.kind in ("state_kind_changed", "admission_changed") and c.state:
            touched.add(c.state)
        if c.state is None or c.event is None:
            continue
        touched.add(c.state)
        pair = (c.state, c.event)
        if c.kind in ("transition_added", "rejection_to_transition"):
            marks[pair] = "+"
        elif c.kind in ("transition_retargeted", "actions_changed"):
            marks[pair] = "~" if marks.get(pair) != "+" else "+"
        if c.kind in ("transition_removed", "transition_to_rejection", "transition_retargeted"):
            now = f"now {c.new}" if c.new else "pair gone"
            gone.setdefault(c.state, []).append(f"{c.event} {c.old} ({now})")

    def label(o: Outcome) -> str:
        mark = marks.get((o.source, o.event), "")
        text = o.event + (f" / {', '.join(o.actions)}" if o.actions else "")
        return f"{mark} {text}" if mark else text

    lines = ["%% spec-diff: the new machine. Edge marks: + added, ~ changed; notes '- was:' list old edges.",
             "stateDiagram-v2", f"    [*] --> {spec.initial}"]
    lines += [f"    {s.name} : {s.name} ({s.kind})" for s in spec.states]
    loops: dict[str, list[str]] = {}
    for o in spec.transitions():
        if o.is_self_loop:
            loops.setdefault(o.source, []).append(label(o))
        else:
            lines.append(f"    {o.source} --> {o.target} : {label(o)}")
    for s in spec.state_names:
        notes = []
        if loops.get(s):
            notes.append("stays on: " + "; ".join(loops[s]))
        if s in gone:
            notes.append("- was: " + "; ".join(gone[s]))
        if notes:
            lines.append(f"    note right of {s}")
            lines += [f"        {n}" for n in notes]
            lines.append("    end note")
    present = set(spec.state_names)
    added = [s for s in spec.state_names if s in added_states]
    changed = [s for s in spec.state_names if s in touched and s not in added_states and s in present]
    if added:
        lines.append("    classDef added fill:#d1fae5,stroke:#047857,stroke-width:2px")
        lines.append(f"    class {','.join(added)} added")
    if changed:
        lines.append("    classDef changed fill:#fef3c7,stroke:#b45309,stroke-width:2px")
        lines.append(f"    class {','.join(changed)} changed")
    return "\n".join(lines) + "\n"


def _cell(text: str | None) -> str:
    if text is None:
        return "—"
    return text.replace("|", "\\|").replace("\n", " ") or "(empty)"


def _code(text: str | None) -> str:
    return "—" if text is None else f"`{_cell(text)}`"


_STATUS_CELLS = {"regressed": "**⚠ regressed**", "improved": "improved", "added": "new obligation",
                 "removed": "obligation removed", "fails": "still fails", "holds": "holds"}


def _side_cell(s: ObligationStatus | None) -> str:
    return "—" if s is None else ("✅ holds" if s.holds else "❌ fails")


def render_markdown(diff: SpecDiff) -> str:
    """The diff as Markdown for a pull-request comment (headline, changes, obligations, diagram)."""
    out = [f"## beambots spec-diff: `{diff.old.label}` → `{diff.new.label}`", "", f"**{diff.headline}**", ""]
    if diff.old.kind == "spec":
        out.append(f"old sha256 `{diff.old.sha256[:12]}` · new sha256 `{diff.new.sha256[:12]}` · "
                   f"{len(diff.new.spec.states)} states, {len(diff.new.spec.events)} events, "
                   f"proof depth {diff.depth}")
        out.append("")
    for o in diff.regressed:
        out.append(f"### ⚠ `{o.name}` regressed")
        out.append("")
        out.append(f"Held on `{diff.old.label}`; fails on `{diff.new.label}`: {_cell(o.new.message)}")
        out.append("")
        if o.new.trace:
            out.append("Counterexample on the new side:")
            out.append("")
            out.append("```")
            out.append(o.new.trace_text)
            out.append("```")
            out.append("")

    if diff.weakening:
        out += [f"### ⚠ Needs review: {_n(len(diff.weakening), 'weakening edit')}", "",
                "Each is an edit a systematic mutant makes: it can make a robot less safe even where every "
                "obligation still holds. A reviewer must agree with each one.", ""]
        out += [f"- `{c.key}`: {_code(c.old)} became {_code(c.new)}" + (f" (mutant `{c.mutant}`)" if c.mutant else "")
                for c in diff.weakening]
        out.append("")
    semantic = diff.semantic_changes
    docs = [c for c in diff.changes if not c.semantic]
    if semantic:
        out += [f"### Changes ({len(semantic)})", "", "| change | key | old | new |", "|---|---|---|---|"]
        out += [f"| {_KIND_TITLES.get(c.kind, c.kind)} | `{c.key}` | {_code(c.old)} | {_code(c.new)} |"
                for c in semantic]
        out.append("")
    if docs:
        out += ["<details><summary>" + _n(len(docs), "documentation edit") + " (no behaviour change)</summary>",
                "", "| key | old | new |", "|---|---|---|"]
        out += [f"| `{c.key}` | {_cell(c.old)} | {_cell(c.new)} |" for c in docs]
        out += ["", "</details>", ""]

    out += ["### Proof obligations", ""]
    if diff.proofs_note:
        out += [f"Not checked: {diff.proofs_note}.", ""]
    else:
        notable = [o for o in diff.obligations if o.status != "holds"]
        steady = [o for o in diff.obligations if o.status == "holds"]
        if notable:
            out += ["| obligation | old | new | |", "|---|---|---|---|"]
            for o in notable:
                detail = o.new.message if o.new is not None and not o.new.holds else ""
                out.append(f"| `{o.name}` | {_side_cell(o.old)} | {_side_cell(o.new)} | "
                           f"{_STATUS_CELLS[o.status]}{': ' + _cell(detail) if detail else ''} |")
            out.append("")
        if steady:
            out += [f"<details><summary>{_n(len(steady), 'obligation')} hold on both sides</summary>", "",
                    ", ".join(f"`{o.name}`" for o in steady), "", "</details>", ""]
    if diff.mutation is not None:
        a, b = diff.mutation
        out += [f"Mutation score: old {a.killed}/{a.total}, new {b.killed}/{b.total}"
                + (f" (survivors on new: {', '.join(b.survivors)})" if b.survivors else ""), ""]
    if diff.new.kind == "spec":
        out += ["### The new machine", "", "```mermaid", render_mermaid(diff.new.spec, diff.changes).rstrip(),
                "```", ""]
    return "\n".join(out)


def render_json(diff: SpecDiff) -> str:
    """The diff as a stable JSON object (the keys are documented in docs/spec-diff.md)."""
    def side(s: Side) -> dict[str, Any]:
        return {"arg": s.arg, "kind": s.kind, "origin": s.origin, "sha256": s.sha256,
                "name": s.spec.name if s.spec is not None else s.robot.name}

    data = {
        "format": JSON_FORMAT,
        "old": side(diff.old),
        "new": side(diff.new),
        "changes": [c.to_json() for c in diff.changes],
        "obligations": [o.to_json() for o in diff.obligations],
        "regressed": [o.name for o in diff.regressed],
        "verdict": diff.verdict,
        "needs_review": [c.key for c in diff.weakening],
        "mutation": None if diff.mutation is None else {"old": diff.mutation[0].to_json(),
                                                         "new": diff.mutation[1].to_json()},
        "summary": {
            "headline": diff.headline,
            "semantic_changes": len(diff.semantic_changes),
            "documentation_changes": len(diff.changes) - len(diff.semantic_changes),
            "regressed": len(diff.regressed),
            "improved": len(diff.improved),
            "failing": len(diff.failing),
            "proofs_checked": not diff.proofs_note,
            "proofs_note": diff.proofs_note,
            "depth": diff.depth,
            "exit_status": diff.exit_status,
            "verdict": diff.verdict,
            "weakening": len(diff.weakening),
        },
    }
    return json.dumps(data, indent=2, ensure_ascii=False) + "\n"


# -- command line ---------------------------------------------------------------------

_HELP = "what a spec (or robot definition) change does to behaviour and to the proofs"
_DESCRIPTION = (
    "Compare two safety specs semantically: states, events, every (state, event) outcome, "
    "command admission and invariants, and each proof obligation on both sides. An obligation "
    "that held on OLD and fails on NEW is the headline, with its counterexample. Prints Markdown "
    "for a pull-request comment (or JSON). Exit status: 0 nothing that held now fails, "
    "1 an obligation regressed, 2 bad input.")
_EPILOG = (
    "Each side is, by the first rule that applies: an existing file; MODULE:CLASS (two dotted "
    "Python names, no '/' nor '.toml', and the module imports) for a Robot subclass; "
    "REV:PATH read with git (PATH from the repository root). "
    "Example: beambots spec-diff main:spec/safety.toml spec/safety.toml")


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("old", metavar="OLD", help="the spec before the change: FILE, REV:PATH or MODULE:CLASS")
    p.add_argument("new", metavar="NEW", help="the spec after the change: FILE, REV:PATH or MODULE:CLASS")
    p.add_argument("--format", choices=("markdown", "json"), default="markdown",
                   help="output format (default: markdown, for a pull-request comment)")
    p.add_argument("--depth", type=_positive, default=DEFAULT_DEPTH,
                   help=f"bounded model-checking depth of the temporal obligations (default {DEFAULT_DEPTH})")
    p.add_argument("--mutation", action="store_true",
                   help="also compute the mutation score of both sides (slow: tens of seconds per side)")
    p.set_defaults(func=run)


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``spec-diff`` sub-command to the ``beambots`` parser; ``args.func(args)`` runs it."""
    p = subparsers.add_parser("spec-diff", help=_HELP, description=_DESCRIPTION, epilog=_EPILOG)
    _configure(p)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``spec-diff`` from parsed arguments; prints the report, returns the exit status."""
    try:
        diff = spec_diff(args.old, args.new, depth=args.depth, mutation=args.mutation)
    except SpecError as exc:
        print(f"beambots spec-diff: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(render_json(diff) if args.format == "json" else render_markdown(diff))
    return diff.exit_status


def main(argv: Sequence[str] | None = None) -> int:
    """``beambots spec-diff`` as a stand-alone entry point (``python -m beambots.specdiff``).

    Returns:
        0 when nothing that held now fails, 1 when an obligation regressed, 2 on bad input.
    """
    p = argparse.ArgumentParser(prog="beambots spec-diff", description=_DESCRIPTION, epilog=_EPILOG)
    _configure(p)
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on a usage error and 0 on --help
        return int(exc.code or 0)
    return run(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
