"""The guardian wire protocol: JSON lines over a Unix stream socket, validated strictly.

Never pickle: a message is one UTF-8 JSON object on one line, at most
:data:`MAX_LINE` bytes. Every message has a ``type``; each type has an exact field
set (:data:`SCHEMAS`). Anything else (bad UTF-8 or JSON, not an object, unknown
type, a missing, unknown or mistyped field, an oversize line) raises
:class:`ProtocolError`, and whoever reads it logs the reason and drops the
connection: a peer that sends one forged or malformed line is not trusted with the
next.

Connections and roles (docs/guardian.md "Protocol"):

* ``control``: one per robot session. Robot to guardian: ``hello``, ``heartbeat``,
  ``state``, ``transition``, ``record``, ``unregister``, ``clean_stop``. Guardian to
  robot: ``welcome``, ``alive`` (the answer to each heartbeat: how the robot knows
  the guardian is not hung), ``guardian_disarm`` (the guardian acted on its own).
* ``runner``: request/response, any number per session (one per concurrent
  request). Robot to guardian: ``hello``, ``register``, ``disarm``. Guardian to
  robot: ``welcome``, ``registered``, ``refused``, ``accepted`` (a disarm request
  was read and its callbacks are starting), ``result``.
"""

from __future__ import annotations

import json
import math
import re
import socket
import struct
from collections.abc import Callable, Mapping
from typing import Any

from beambots._generated import Event, SafetyState
from beambots.journal import KINDS as _JOURNAL_KINDS
from beambots.safety._executor import EXCEPTION, RETURNED_ERROR, TIMEOUT

__all__ = ["ProtocolError", "MAX_LINE", "MAX_SECONDS", "VERSION", "SCHEMAS", "TO_GUARDIAN", "TO_ROBOT", "encode",
           "decode", "LineReader", "peer_credentials", "CALLBACK_REF", "STATES", "EVENTS", "KINDS", "RECORD_KINDS",
           "MAX_DEPTH", "json_depth", "encode_unchecked"]

VERSION = 1
MAX_LINE = 256 * 1024  # bytes, newline excluded: generous for opts, bounded for a forger
MAX_ENTRIES = 4096
MAX_DEPTH = 32  # JSON nesting: our messages need 4; opts get the rest
MAX_SECONDS = 3600.0  # the longest timeout or window the wire carries (checked before sending)
NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.:-]{0,127}")
CALLBACK_REF = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*"
                          r"(\.[A-Za-z_][A-Za-z0-9_]*)*")
# The vocabulary comes from the generated machine, the journal and the executor, never
# typed here: a state added to the spec is a state the guardian accepts on the wire.
STATES = tuple(s.value for s in SafetyState)
EVENTS = tuple(e.value for e in Event)
KINDS = (RETURNED_ERROR, EXCEPTION, TIMEOUT)
#: Journal kinds a robot may send as ``record``: transitions travel as their own
#: message type, and clean stops and the guardian's own records are the guardian's.
RECORD_KINDS = tuple(sorted(_JOURNAL_KINDS - {"transition", "clean_stop", "guardian"}))


class ProtocolError(ValueError):
    """A line that is not a valid message; the connection it came on is dropped."""


# --------------------------------------------------------------- field checks
Check = Callable[[Any], str | None]  # returns a complaint or None


def _int(v: Any) -> str | None:
    return None if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else "a whole number >= 0"


def _pos(v: Any) -> str | None:
    ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and 0 < v <= MAX_SECONDS
    return None if ok else f"a number of seconds in (0, {MAX_SECONDS:g}]"


def _secs(v: Any) -> str | None:
    ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
    return None if ok else "a number of seconds >= 0"


def _name(v: Any) -> str | None:
    return None if isinstance(v, str) and NAME.fullmatch(v) else "a robot name ([A-Za-z0-9_.:-], 1-128 chars)"


def _text(v: Any) -> str | None:
    return None if isinstance(v, str) and len(v) <= 65536 else "a string"


def _opt_text(v: Any) -> str | None:
    return None if v is None else _text(v)


def _bool(v: Any) -> str | None:
    return None if isinstance(v, bool) else "true or false"


def _state(v: Any) -> str | None:
    return None if v in STATES else f"one of {list(STATES)}"


def _opt_state(v: Any) -> str | None:
    return None if v is None else _state(v)


def _opt_event(v: Any) -> str | None:
    return None if v is None or v in EVENTS else f"null or one of {list(EVENTS)}"


def _path(v: Any) -> str | None:
    ok = isinstance(v, list) and 0 < len(v) <= 64 and all(isinstance(p, str) and 0 < len(p) <= 256 for p in v)
    return None if ok else "a component path: a non-empty list of non-empty strings"


def _ref(v: Any) -> str | None:
    return None if isinstance(v, str) and len(v) <= 1024 and CALLBACK_REF.fullmatch(v) else \
        "an importable callback reference 'package.module:Qual.name'"


def _object(v: Any) -> str | None:
    return None if isinstance(v, dict) else "a JSON object"


def _role(v: Any) -> str | None:
    return None if v in ("control", "runner") else "'control' or 'runner'"


def _token(v: Any) -> str | None:
    return None if isinstance(v, str) and re.fullmatch(r"[0-9a-f]{32}", v) else "a 32-hex-digit session token"


def _record_kind(v: Any) -> str | None:
    return None if v in RECORD_KINDS else f"a journal record kind ({', '.join(RECORD_KINDS)})"


def _list_of(schema: Mapping[str, tuple[Check, bool]], limit: int) -> Check:
    def check(v: Any) -> str | None:
        if not isinstance(v, list) or len(v) > limit:
            return f"a list of at most {limit} objects"
        for i, item in enumerate(v):
            why = _check_fields(item, schema)
            if why:
                return f"item {i}: {why}"
        return None
    return check


def _kind(v: Any) -> str | None:
    return None if v is None or v in KINDS else f"null or one of {list(KINDS)}"


_ENTRY = {"path": (_path, True), "callback": (_ref, True), "opts": (_object, True)}
_RESULT = {"path": (_path, True), "ok": (_bool, True), "kind": (_kind, True), "detail": (_text, True),
           "seconds": (_secs, True)}
_FAILURE = {"path": (_path, True), "kind": (_kind, True), "detail": (_text, True)}

#: type -> {field: (check, required)}; ``type`` itself is implied.
SCHEMAS: dict[str, dict[str, tuple[Check, bool]]] = {
    # robot -> guardian
    "hello": {"v": (_int, True), "role": (_role, True), "robot": (_name, True), "window": (_pos, False),
              "timeout": (_pos, False), "session": (_token, False)},
    "heartbeat": {"seq": (_int, True)},
    "state": {"state": (_state, True), "cause": (_opt_text, True)},
    "transition": {"from_state": (_opt_state, True), "to_state": (_state, True), "event": (_opt_event, True),
                   "cause": (_opt_text, True)},
    "record": {"kind": (_record_kind, True), "fields": (_object, True)},
    "unregister": {"path": (_path, True)},
    "clean_stop": {},
    "register": {"id": (_int, True), "path": (_path, True), "callback": (_ref, True), "opts": (_object, True)},
    "disarm": {"id": (_int, True), "timeout": (_pos, True), "entries": (_list_of(_ENTRY, MAX_ENTRIES), True)},
    # guardian -> robot
    "welcome": {"v": (_int, True), "session": (_token, True), "pid": (_int, True)},
    "alive": {"seq": (_int, True)},
    "accepted": {"id": (_int, True)},
    "registered": {"id": (_int, True)},
    "refused": {"id": (_int, True), "reason": (_text, True)},
    "result": {"id": (_int, True), "seconds": (_secs, True), "results": (_list_of(_RESULT, MAX_ENTRIES), True)},
    "guardian_disarm": {"state": (_state, True), "reason": (_text, True),
                        "failures": (_list_of(_FAILURE, MAX_ENTRIES), True)},
}

TO_GUARDIAN = {"control": frozenset({"heartbeat", "state", "transition", "record", "unregister", "clean_stop"}),
               "runner": frozenset({"register", "disarm"})}
TO_ROBOT = {"control": frozenset({"guardian_disarm", "alive"}),
            "runner": frozenset({"accepted", "registered", "refused", "result"})}


def _check_fields(msg: Any, schema: Mapping[str, tuple[Check, bool]]) -> str | None:
    if not isinstance(msg, dict):
        return f"expected a JSON object, got {type(msg).__name__}"
    unknown = sorted(set(msg) - set(schema) - {"type"})
    if unknown:
        return f"unknown field(s) {unknown}"
    for field, (check, required) in schema.items():
        if field not in msg:
            if required:
                return f"missing field {field!r}"
            continue
        why = check(msg[field])
        if why:
            return f"field {field!r} must be {why}, got {_short(msg[field])}"
    return None


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 80 else r[:77] + "..."


def decode(line: bytes, allowed: frozenset[str] | set[str]) -> dict[str, Any]:
    """Parse and validate one line (without its newline).

    Args:
        line: the raw bytes.
        allowed: the message types acceptable at this point of the conversation.

    Raises:
        ProtocolError: naming what is wrong (never echoing more than 80 characters).
    """
    if len(line) > MAX_LINE:
        raise ProtocolError(f"line of {len(line)} bytes exceeds the {MAX_LINE}-byte limit")
    # Counting brackets in C first keeps the exact scan off ordinary messages.
    depth = json_depth(line) if line.count(b"[") + line.count(b"{") > MAX_DEPTH else 0
    if depth > MAX_DEPTH:
        # json.loads recurses once per level: a 2 KB line of brackets would raise
        # RecursionError (not a ValueError) in the reader thread.
        raise ProtocolError(f"JSON nested {depth} levels deep; the limit is {MAX_DEPTH}")
    try:
        msg = json.loads(line.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as exc:
        raise ProtocolError(f"not a JSON line: {exc}") from None
    if not isinstance(msg, dict):
        raise ProtocolError(f"expected a JSON object, got {type(msg).__name__}")
    mtype = msg.get("type")
    if mtype not in SCHEMAS:
        raise ProtocolError(f"unknown message type {_short(mtype)}")
    if mtype not in allowed:
        raise ProtocolError(f"message type {mtype!r} not allowed here (expected one of {sorted(allowed)})")
    why = _check_fields(msg, SCHEMAS[mtype])
    if why:
        raise ProtocolError(f"{mtype}: {why}")
    return msg


def json_depth(data: bytes | str) -> int:
    """The deepest bracket nesting of a JSON text, counted without parsing it.

    Brackets inside strings do not count (escaped quotes are skipped). Linear time, no
    recursion: safe on any input, so it can run before the recursive parser.
    """
    text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def encode(msg: Mapping[str, Any]) -> bytes:
    """Validate one of our own messages and serialise it as a JSON line.

    Raises:
        ProtocolError: the message breaks its schema or exceeds :data:`MAX_LINE`
            (e.g. registration opts too large), so we never send what the peer
            would have to refuse.
    """
    mtype = msg.get("type")
    if mtype not in SCHEMAS:
        raise ProtocolError(f"unknown message type {mtype!r}")
    why = _check_fields(dict(msg), SCHEMAS[mtype])
    if why:
        raise ProtocolError(f"{mtype}: {why}")
    data = encode_unchecked(msg)
    if len(data) > MAX_LINE:
        raise ProtocolError(f"{mtype}: message of {len(data)} bytes exceeds the {MAX_LINE}-byte limit")
    return data + b"\n"


def encode_unchecked(msg: Mapping[str, Any]) -> bytes:
    """The JSON bytes of ``msg`` (no newline, no schema or size check): for sizing."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


class LineReader:
    """Splits a stream socket into lines, refusing any longer than :data:`MAX_LINE`."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._buf = bytearray()

    def read_line(self) -> bytes | None:
        """The next line, or None at end of stream. Blocks per the socket's mode.

        Raises:
            ProtocolError: a line grew past the limit (the rest is not read).
            TimeoutError / OSError: from the socket.
        """
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                line = bytes(self._buf[:i])
                del self._buf[:i + 1]
                return line
            if len(self._buf) > MAX_LINE:
                raise ProtocolError(f"line longer than the {MAX_LINE}-byte limit")
            data = self.sock.recv(65536)
            if not data:
                return None
            self._buf += data


_UCRED = struct.Struct("3i")  # struct ucred {pid_t pid; uid_t uid; gid_t gid;} on Linux


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """``(pid, uid, gid)`` of the process that connected (or created) the peer socket.

    Linux ``SO_PEERCRED``: the kernel records the credentials at ``connect()``, so a
    client cannot forge them with its messages.
    """
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size)
    pid, uid, gid = _UCRED.unpack(raw)
    return pid, uid, gid
