"""``beambots fleet status | estop | release | arm | disarm | force-disarm``.

Exit codes as the rest of the CLI: 0 ok, 1 the fleet or a robot refused (or did not
confirm), 2 bad input (no URL, unknown robot, missing --reason).
"""

from __future__ import annotations

import argparse
import getpass
import json
import os
import sys
from typing import Any

from ..errors import DefinitionError
from . import _messages as m
from ._client import ActionFailed, FleetClient, RobotView
from ._config import ENV_CA_FILE, ENV_URL
from ._mqtt import FleetUnavailable

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``beambots fleet`` on the top-level subcommands."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--url", help=f"broker, mqtt[s]://[user:password@]host[:port] (default: ${ENV_URL})")
    common.add_argument("--interface", default="uagv", help="VDA 5050 interfaceName (default uagv)")
    common.add_argument("--ca-file", help=f"CA certificate of an mqtts:// broker (default: ${ENV_CA_FILE})")
    common.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the broker and robots")

    p = sub.add_parser("fleet", help="robots on an MQTT broker (VDA 5050): status, e-stop, release, commands",
                       description="Talk to every robot of a fleet through its MQTT broker. The broker comes "
                       f"from --url, else ${ENV_URL}.")
    fs = p.add_subparsers(dest="fleet_command", required=True, metavar="ACTION")

    s = fs.add_parser("status", parents=[common], help="every robot: safety state, connection, e-stop, age")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.set_defaults(func=_cmd(_status))

    e = fs.add_parser("estop", parents=[common], help="disarm every robot and hold them until release",
                      description="Publish the fleet e-stop (retained): every robot disarms (cause fleet_estop) "
                      "and refuses arm (code fleet_estop) until beambots fleet release; a robot that connects "
                      "later is held too.")
    e.add_argument("--operator", help="who holds the e-stop (default: your user name)")
    e.add_argument("--reason", default="", help="why")
    e.set_defaults(func=_cmd(_estop))

    r = fs.add_parser("release", parents=[common], help="release the fleet e-stop (names who and why)")
    r.add_argument("--operator", required=True, help="who releases")
    r.add_argument("--reason", required=True, help="why it is safe again")
    r.set_defaults(func=_cmd(_release))

    for name, action, text in (("arm", m.ARM, "arm one robot (routed like the API)"),
                               ("disarm", m.DISARM, "disarm one robot (routed like the API)"),
                               ("force-disarm", m.FORCE_DISARM, "acknowledge one robot's error")):
        a = fs.add_parser(name, parents=[common], help=text)
        a.add_argument("robot", metavar="ROBOT", help="serialNumber, or manufacturer/serialNumber")
        if action == m.FORCE_DISARM:
            a.add_argument("--operator", required=True, help="who acknowledges")
            a.add_argument("--reason", required=True, help="what was checked")
        a.set_defaults(func=_cmd(_act), fleet_action=action)


class _Fail(Exception):
    def __init__(self, status: int, message: str) -> None:
        self.status = status
        super().__init__(message)


def _cmd(body: Any) -> Any:
    def run(args: argparse.Namespace) -> int:
        try:
            return body(args)
        except _Fail as exc:
            print(f"beambots fleet: {exc}", file=sys.stderr)
            return exc.status
        except (DefinitionError, LookupError) as exc:
            print(f"beambots fleet: {exc.args[0] if exc.args else exc}", file=sys.stderr)
            return 2
        except FleetUnavailable as exc:
            print(f"beambots fleet: {exc} [code: {exc.code}]", file=sys.stderr)
            return 1

    return run


def _client(args: argparse.Namespace) -> FleetClient:
    url = args.url or os.environ.get(ENV_URL)
    if not url:
        raise _Fail(2, f"no broker: give --url mqtt://host:1883 or set {ENV_URL}")
    ca = args.ca_file or os.environ.get(ENV_CA_FILE) or None
    return FleetClient(url, interface=args.interface, ca_file=ca, timeout=args.timeout)  # `with` connects


def _status(args: argparse.Namespace) -> int:
    with _client(args) as fleet:
        views = fleet.robots()
        held = fleet.estop_held
    if args.json:
        print(json.dumps({"estop": held, "robots": [_row(v) for v in views]}, indent=2))
        return 0
    print(f"fleet e-stop: {'HELD by ' + held.get('operator', '?') + ': ' + held.get('reason', '') if held else 'released'}")
    if not views:
        print("no robots")
        return 0
    rows = [("ROBOT", "SAFETY", "CONNECTION", "E-STOP", "STATE AGE")]
    for v in views:
        r = _row(v)
        rows.append((r["robot"], r["safety_state"] or "-", r["connection"] or "-", "REMOTE" if r["held"] else "-",
                     "-" if r["age"] is None else f"{r['age']:.1f} s"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip())
    return 0


def _row(v: RobotView) -> dict[str, Any]:
    age = v.age()
    return {"robot": v.key, "safety_state": v.safety_state, "connection": v.connection, "held": v.held,
            "age": None if age is None else round(age, 3)}


def _estop(args: argparse.Namespace) -> int:
    operator = args.operator or getpass.getuser()
    with _client(args) as fleet:
        pending = fleet.estop(operator=operator, reason=args.reason, wait=args.timeout)
        views = fleet.robots()
    online = [v for v in views if v.connection == m.ONLINE]
    print(f"fleet e-stop HELD by {operator}; {len(online) - len(pending)} of {len(online)} online robots "
          "confirmed disarmed and held")
    for v in pending:
        print(f"  NOT CONFIRMED: {v.key} ({v.safety_state}, e-stop {'held' if v.held else 'not seen'})")
    return 1 if pending else 0


def _release(args: argparse.Namespace) -> int:
    with _client(args) as fleet:
        pending = fleet.release(operator=args.operator, reason=args.reason, wait=args.timeout)
    print(f"fleet e-stop released by {args.operator}: {args.reason}")
    for v in pending:
        print(f"  still held: {v.key}")
    return 1 if pending else 0


def _act(args: argparse.Namespace) -> int:
    params = {"operator": args.operator, "reason": args.reason} if args.fleet_action == m.FORCE_DISARM else {}
    with _client(args) as fleet:
        try:
            fleet.act(args.robot, args.fleet_action, timeout=args.timeout, **params)
        except ActionFailed as exc:
            print(f"beambots fleet: {exc} [code: {exc.code}]", file=sys.stderr)
            return 1
        view = fleet.find(args.robot)
    print(f"{view.key}: {args.fleet_action} done; safety state {view.safety_state}")
    return 0
