"""What ``beambots status`` shows for one running robot, as JSON-ready data."""

from __future__ import annotations

import os
from typing import Any

from ..errors import SafetyError
from ._client import process_alive
from ._protocol import jsonable

def robot_status(robot: Any) -> dict[str, Any]:
    """Everything ``beambots status`` shows for one running robot, as JSON-ready data.

    Runs on the operator server's connection thread; every read is lock-free or short
    (the controller's reads never wait behind a disarm: docs/safety-runtime.md).
    """
    from .. import safety

    ctl = robot.safety_controller
    cls = type(robot)
    out: dict[str, Any] = {"name": robot.name, "pid": os.getpid(),
                           "definition": f"{cls.__module__}:{cls.__qualname__}"}
    try:
        out["safety_state"] = str(ctl.state(robot.name))
        out["last_causes"] = jsonable(ctl.last_causes(robot.name))
        out["arm_blockers"] = jsonable(safety.arm_blockers(robot))
        report = ctl.last_report(robot.name)
        out["registrations"] = ["/".join(e.path) for e in ctl.registrations(robot.name)]
    except SafetyError as exc:
        # The robot was forgotten by its controller (robot_down) but not stopped yet.
        out.update(safety_state=None, last_causes=None, arm_blockers=[exc.code], registrations=[],
                   note=str(exc))
        report = None
    try:
        out["operational_state"] = robot.operational_state
    except SafetyError:
        out["operational_state"] = None
    out["last_disarm"] = None if report is None else {
        "ok": report.ok, "seconds": report.seconds, "callbacks": len(report.results),
        "failures": [{"path": "/".join(p), "kind": k, "detail": d} for p, k, d in report.failures]}
    out["guardian"] = _guardian_health(robot)
    settings = getattr(robot, "settings", None)
    out["journal"] = getattr(settings, "journal", None)
    return out


def _guardian_health(robot: Any) -> dict[str, Any] | None:
    guardian = getattr(robot, "_guardian", None)
    if guardian is None:
        return None
    # GuardianClient's documented attributes: ``healthy`` is False while no live
    # guardian serves the robot (lost, being restarted); its pid comes from SO_PEERCRED.
    healthy = getattr(guardian, "healthy", None)
    pid = getattr(guardian, "guardian_pid", None)
    if not isinstance(healthy, bool):
        # Say plainly that we cannot tell, rather than report a health we did not read.
        return {"known": False, "detail": f"{type(guardian).__name__} has no 'healthy' flag to read"}
    alive = process_alive(pid) if isinstance(pid, int) and pid > 0 else None
    return {"known": True, "healthy": healthy and alive is not False, "connected": healthy, "pid": pid,
            "process_alive": alive, "window": getattr(guardian, "window", None),
            "lost_reason": getattr(guardian, "lost_reason", None),
            "restarts": getattr(guardian, "restarts", None),
            "guardian_disarms": getattr(guardian, "guardian_disarms", None)}
