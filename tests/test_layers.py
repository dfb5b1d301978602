"""The layer rule, read from the source: data flows down and no module imports a layer above it.

``safety`` ← ``robot`` ← ``_services`` (the assembly) ← ``fleet`` / ``operator`` /
``guardian``, and the tools above them (docs/design.md "Layers"). Every import of every
module under ``src/beambots`` is parsed with :mod:`ast` (module level, inside functions,
under ``TYPE_CHECKING``, and ``importlib.import_module`` / ``__import__`` with a literal
name), so an import moved into a function to dodge a cycle is still seen.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

import beambots

SRC = Path(beambots.__file__).parent

#: Layers above the robot runtime: the services it is handed and the tools.
ABOVE_ROBOT = frozenset({"fleet", "operator", "guardian", "console", "mcp_server", "_services", "cli", "_cli_ops",
                         "demo", "testing", "journal"})
#: What each lower layer may import (besides itself), so a new upward import fails by name.
ALLOWED = {
    # _text: the leaf that renders what a robot reports; _wire: the name rule the operator
    # tools address robots by (both import nothing of ours)
    "safety": frozenset({"_generated", "errors", "pubsub", "_text", "_wire"}),
    "robot": frozenset({"_generated", "errors", "pubsub", "safety", "supervision"}),
}


def _module_name(path: Path, root: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts.pop()
    return ".".join(parts), is_package


def imports_of(path: Path, root: Path = SRC) -> list[tuple[int, str]]:
    """Every ``beambots`` module ``path`` imports, with the line, relative imports resolved."""
    module, is_package = _module_name(path, root)
    package = module.split(".") if is_package else module.split(".")[:-1]
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if node.level - 1 > len(package) - 1:
                    raise AssertionError(f"{path}:{node.lineno}: relative import beyond the beambots package")
                base = ".".join(package[: len(package) - (node.level - 1)])
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            # ``from pkg import sub`` may name a submodule: count each name under the package,
            # and the package itself when it is named (``from .. import x`` names only x).
            if node.module:
                found.append((node.lineno, target))
            found += [(node.lineno, f"{target}.{a.name}") for a in node.names if a.name != "*"]
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Name) and node.func.id == "__import__")
                   or (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module"))):
            found.append((node.lineno, node.args[0].value))
    return [(line, name) for line, name in found if name == "beambots" or name.startswith("beambots.")]


def _layer(module: str) -> str:
    """``beambots.robot._tree`` → ``robot``; ``beambots.journal`` → ``journal``; ``beambots`` → ``beambots``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def package_graph(root: Path = SRC) -> dict[str, dict[str, list[str]]]:
    """layer → imported layer → the ``file:line`` of every such import."""
    graph: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for path in sorted(root.rglob("*.py")):
        here = _layer(_module_name(path, root)[0])
        for line, name in imports_of(path, root):
            there = _layer(name)
            # Only real layers count (``beambots`` itself is one: it installs the assembly).
            if there != here and (there == "beambots" or (root / there).is_dir() or (root / f"{there}.py").is_file()):
                where = f"{path.relative_to(root.parent)}:{line}"
                if where not in graph[here][there]:
                    graph[here][there].append(where)
    return graph


GRAPH = package_graph()


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_a_lower_layer_imports_only_what_lies_below_it(layer):
    upward = {there: where for there, where in GRAPH[layer].items() if there not in ALLOWED[layer]}
    assert not upward, f"beambots.{layer} imports layers above it: {dict(upward)}"


def test_the_robot_runtime_imports_no_service_and_no_tool():
    # The named rule, separately, so its failure reads as the rule it breaks.
    assert not set(GRAPH["robot"]) & ABOVE_ROBOT, {k: GRAPH["robot"][k] for k in set(GRAPH["robot"]) & ABOVE_ROBOT}
    assert "robot" not in GRAPH["safety"], GRAPH["safety"]["robot"]


def test_the_runtime_packages_import_one_another_without_a_cycle():
    runtime = {"safety", "robot", "supervision", "pubsub", "journal", "_services", "guardian", "operator", "fleet"}
    edges = {a: {b for b in GRAPH[a] if b in runtime} for a in runtime}
    seen: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(node: str, path: list[str]) -> None:
        seen[node] = 1
        for nxt in sorted(edges[node]):
            if seen.get(nxt) == 1:
                cycle = path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt]
                raise AssertionError(f"import cycle: {' -> '.join(cycle)} ({GRAPH[node][nxt][0]})")
            if nxt not in seen:
                visit(nxt, path + [nxt])
        seen[node] = 2

    for start in sorted(runtime):
        if start not in seen:
            visit(start, [start])


def test_the_assembly_sits_between_the_robot_and_its_services():
    # fleet may import robot (its link drives one); the assembly imports every service.
    assert {"fleet", "guardian", "operator", "journal", "robot"} <= set(GRAPH["_services"])
    assert "_services" not in GRAPH["robot"]
    assert "robot" in GRAPH["fleet"]


def test_the_parser_sees_every_form_of_import(tmp_path):
    # The rule is only as good as what the parser sees: each form below must count.
    pkg = tmp_path / "beambots" / "robot"
    pkg.mkdir(parents=True)
    (tmp_path / "beambots" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from ..fleet import _hook\n")
    (pkg / "_m.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from beambots.guardian import GuardianClient\n"
        "def f():\n    from .. import operator\n"
        "    import importlib\n    importlib.import_module('beambots.console')\n"
        "    __import__('beambots.mcp_server')\n"
        "    import beambots.journal\n")
    for name in ("fleet", "guardian", "operator", "console", "mcp_server"):
        (tmp_path / "beambots" / name).mkdir()
    (tmp_path / "beambots" / "journal.py").write_text("")
    graph = package_graph(tmp_path / "beambots")
    assert set(graph["robot"]) == {"fleet", "guardian", "operator", "console", "mcp_server", "journal"}


def routing_calls_in(root: Path) -> list[str]:
    """Every place under ``root`` that fires a routing event or flips an arm the way a
    routed command does: the spec's routing events (by ``Event`` member or by value) and
    the controller's routing entry points (``fire_routing``, ``escalate``, ``flip_arm``)."""
    from beambots._generated import ROUTING_EVENTS

    members = {e.name for e in ROUTING_EVENTS}
    values = {e.value for e in ROUTING_EVENTS}
    found: list[str] = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            hit = ((isinstance(node, ast.Attribute) and (node.attr in members
                                                         or node.attr in {"fire_routing", "escalate", "flip_arm"}))
                   or (isinstance(node, ast.Constant) and node.value in values))
            if hit:
                found.append(f"{path.relative_to(root.parent)}:{node.lineno}")
    return found


def test_the_robot_runtime_leaves_the_routing_policy_to_the_safety_layer():
    # Routing is decided and classified in safety/_routing.py, in front of the engine;
    # the robot only launches the flagged command (docs/design.md "The flow of a disarm
    # request"). A routing event fired from robot/ would be the policy drifting back.
    assert routing_calls_in(SRC / "robot") == []
    assert routing_calls_in(SRC / "safety")  # the check sees the policy where it is


def test_the_routing_scan_sees_events_and_entry_points(tmp_path):
    pkg = tmp_path / "robot"
    pkg.mkdir()
    (pkg / "_m.py").write_text(
        "def f(ctl, Event):\n"
        "    ctl.fire_routing('r', 'disarm_command_failed')\n"
        "    ctl.fire('r', Event.ARM_COMMAND_FAILED)\n"
        "    ctl.flip_arm('r')\n")
    assert routing_calls_in(pkg) == ["robot/_m.py:2", "robot/_m.py:2", "robot/_m.py:3", "robot/_m.py:4"]
