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
  ``state``, ``transition``, ``pending`` (a step whose callbacks run before its
  commit), ``record``, ``unregister``, ``clean_stop``. Guardian to
  robot: ``welcome``, ``alive`` (the answer to each heartbeat: how the robot knows
  the guardian is not hung), ``guardian_disarm`` (the guardian acted on its own).
* ``runner``: request/response, any number per session (one per concurrent
  request). Robot to guardian: ``hello`` (with the connection's claim pipe attached,
  ``SCM_RIGHTS``: :mod:`._claim`), ``register``, ``disarm``. Guardian to robot:
  ``welcome``, ``registered``, ``refused``, ``accepted`` (a disarm request was read,
  its claim taken, and its callbacks are starting), ``result``.
"""

from __future__ import annotations

import array
import json
import math
import os
import re
import socket
from collections.abc import Callable, Mapping
from typing import Any, Final

from beambots._generated import Event, SafetyState
from beambots._wire import NAME, json_depth, loads_line, peer_credentials
from beambots.errors import BeambotsError
from beambots.journal import KINDS as _JOURNAL_KINDS
from beambots.safety._executor import EXCEPTION, RETURNED_ERROR, TIMEOUT

__all__ = ["ProtocolError", "MAX_LINE", "MAX_SECONDS", "VERSION", "SCHEMAS", "TO_GUARDIAN", "TO_ROBOT", "encode",
           "decode", "LineReader", "peer_credentials", "CALLBACK_REF", "STATES", "EVENTS", "KINDS", "RECORD_KINDS",
           "MAX_DEPTH", "json_depth", "encode_unchecked", "Msg", "Role", "NAME", "Lost",
           "CAUSE_GUARDIAN", "CAUSE_GUARDIAN_LOST", "disarm_request_id"]

VERSION = 1
MAX_LINE = 256 * 1024  # bytes, newline excluded: generous for opts, bounded for a forger
MAX_ENTRIES = 4096
MAX_DEPTH = 32  # JSON nesting: our messages need 4; opts get the rest
MAX_SECONDS = 3600.0  # the longest timeout or window the wire carries (checked before sending)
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


class Msg:
    """Every message type of the wire, named once (the ``type`` field)."""

    HELLO: Final = "hello"
    HEARTBEAT: Final = "heartbeat"
    STATE: Final = "state"
    TRANSITION: Final = "transition"
    PENDING: Final = "pending"
    RECORD: Final = "record"
    UNREGISTER: Final = "unregister"
    CLEAN_STOP: Final = "clean_stop"
    REGISTER: Final = "register"
    DISARM: Final = "disarm"
    WELCOME: Final = "welcome"
    ALIVE: Final = "alive"
    ACCEPTED: Final = "accepted"
    REGISTERED: Final = "registered"
    REFUSED: Final = "refused"
    RESULT: Final = "result"
    GUARDIAN_DISARM: Final = "guardian_disarm"


class Role:
    """The two connection roles a ``hello`` names."""

    CONTROL: Final = "control"
    RUNNER: Final = "runner"


class Lost:
    """Why the guardian found a robot lost (the ``reason`` of its records and notices)."""

    HEARTBEAT: Final = "heartbeat_lost"
    CHANNEL_CLOSED: Final = "channel_closed"
    GUARDIAN_STOPPING: Final = "guardian_stopping"


#: The cause of every transition the guardian commits, and of the robot's own escalation
#: when told the guardian disarmed it.
CAUSE_GUARDIAN: Final = "guardian"
#: The cause of the disarm a robot runs itself when its guardian is lost.
CAUSE_GUARDIAN_LOST: Final = "guardian_lost"


class ProtocolError(ValueError, BeambotsError):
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


def _event(v: Any) -> str | None:
    return None if v in EVENTS else f"one of {list(EVENTS)}"


def _path(v: Any) -> str | None:
    ok = isinstance(v, list) and 0 < len(v) <= 64 and all(isinstance(p, str) and 0 < len(p) <= 256 for p in v)
    return None if ok else "a component path: a non-empty list of non-empty strings"


def _ref(v: Any) -> str | None:
    return None if isinstance(v, str) and len(v) <= 1024 and CALLBACK_REF.fullmatch(v) else \
        "an importable callback reference 'package.module:Qual.name'"


def _object(v: Any) -> str | None:
    return None if isinstance(v, dict) else "a JSON object"


def _role(v: Any) -> str | None:
    return None if v in (Role.CONTROL, Role.RUNNER) else f"{Role.CONTROL!r} or {Role.RUNNER!r}"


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
    Msg.HELLO: {"v": (_int, True), "role": (_role, True), "robot": (_name, True), "window": (_pos, False),
              "timeout": (_pos, False), "session": (_token, False)},
    Msg.HEARTBEAT: {"seq": (_int, True)},
    Msg.STATE: {"state": (_state, True), "cause": (_opt_text, True)},
    Msg.TRANSITION: {"from_state": (_opt_state, True), "to_state": (_state, True), "event": (_opt_event, True),
                   "cause": (_opt_text, True)},
    Msg.PENDING: {"from_state": (_state, True), "to_state": (_state, True), "event": (_event, True),
                "cause": (_opt_text, True)},
    Msg.RECORD: {"kind": (_record_kind, True), "fields": (_object, True)},
    Msg.UNREGISTER: {"path": (_path, True)},
    Msg.CLEAN_STOP: {},
    Msg.REGISTER: {"id": (_int, True), "path": (_path, True), "callback": (_ref, True), "opts": (_object, True)},
    Msg.DISARM: {"id": (_int, True), "timeout": (_pos, True), "entries": (_list_of(_ENTRY, MAX_ENTRIES), True)},
    # guardian -> robot
    Msg.WELCOME: {"v": (_int, True), "session": (_token, True), "pid": (_int, True)},
    Msg.ALIVE: {"seq": (_int, True)},
    Msg.ACCEPTED: {"id": (_int, True)},
    Msg.REGISTERED: {"id": (_int, True)},
    Msg.REFUSED: {"id": (_int, True), "reason": (_text, True)},
    Msg.RESULT: {"id": (_int, True), "seconds": (_secs, True), "results": (_list_of(_RESULT, MAX_ENTRIES), True)},
    Msg.GUARDIAN_DISARM: {"state": (_state, True), "reason": (_text, True),
                        "failures": (_list_of(_FAILURE, MAX_ENTRIES), True)},
}

TO_GUARDIAN = {Role.CONTROL: frozenset({Msg.HEARTBEAT, Msg.STATE, Msg.TRANSITION, Msg.PENDING, Msg.RECORD,
                                        Msg.UNREGISTER, Msg.CLEAN_STOP}),
               Role.RUNNER: frozenset({Msg.REGISTER, Msg.DISARM})}
TO_ROBOT = {Role.CONTROL: frozenset({Msg.GUARDIAN_DISARM, Msg.ALIVE}),
            Role.RUNNER: frozenset({Msg.ACCEPTED, Msg.REGISTERED, Msg.REFUSED, Msg.RESULT})}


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


_DISARM_HEAD = b'{"type":"' + Msg.DISARM.encode() + b'",'
_ID_TAIL = re.compile(rb',"id":(\d{1,15})\}\Z')


def disarm_request_id(line: bytes) -> int | None:
    """The id of a disarm request as :func:`encode` lays it out (``type`` first, ``id``
    last), read without parsing the line; None for any other line.

    Lets the guardian acknowledge a large request before validating it. The line is
    still decoded (:func:`decode`) before anything runs, and refused (the connection
    dropped) if it is not a valid disarm request with that id.
    """
    if not line.startswith(_DISARM_HEAD):
        return None
    m = _ID_TAIL.search(line, max(0, len(line) - 32))
    return int(m.group(1)) if m else None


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
    try:
        # The shared strict reader: nesting bounded before parsing, duplicate keys refused.
        msg = loads_line(line, max_depth=MAX_DEPTH)
    except ValueError as exc:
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
        #: Lines returned so far. Counted before a line leaves the buffer, so that
        #: another thread always sees it in one place or the other (a watch asking
        #: whether words are waiting: :meth:`has_line`, or more lines out than handled).
        self.lines_out = 0

    def read_line(self) -> bytes | None:
        """The next line, or None at end of stream. Blocks per the socket's mode.

        Raises:
            ProtocolError: a line grew past the limit (the rest is not read).
            TimeoutError / OSError: from the socket.
        """
        while (line := self._take_line()) is None:
            data = self.sock.recv(65536)
            if not data:
                return None
            self._buf += data
        return line

    def _take_line(self) -> bytes | None:
        """The first whole line of the buffer, taken out of it (None: none yet).

        Raises:
            ProtocolError: the buffer holds more than a line may (the rest is not read).
        """
        i = self._buf.find(b"\n")
        if i < 0:
            if len(self._buf) > MAX_LINE:
                raise ProtocolError(f"line longer than the {MAX_LINE}-byte limit")
            return None
        line = bytes(self._buf[:i])
        self.lines_out += 1  # before the line leaves the buffer (see lines_out)
        del self._buf[:i + 1]
        return line

    def read_line_and_fds(self, max_fds: int) -> tuple[bytes | None, list[int]]:
        """The next line and the descriptors passed with it (``SCM_RIGHTS``): a hello.

        Received close-on-exec. The caller owns the descriptors returned; on any
        error they are closed here.

        Raises:
            ProtocolError: more than ``max_fds`` descriptors came (all are closed), or
                the line grew past the limit.
            TimeoutError / OSError: from the socket.
        """
        fds: list[int] = []
        try:
            while (line := self._take_line()) is None:
                size = array.array("i").itemsize
                data, ancillary, flags, _ = self.sock.recvmsg(65536, socket.CMSG_SPACE((max_fds + 1) * size),
                                                              socket.MSG_CMSG_CLOEXEC)
                for level, kind, payload in ancillary:
                    if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
                        got = array.array("i")
                        got.frombytes(payload[:len(payload) - len(payload) % size])
                        fds += got.tolist()
                if flags & socket.MSG_CTRUNC:
                    raise ProtocolError(f"more than {max_fds} descriptors passed (at most {max_fds} expected)")
                if len(fds) > max_fds:
                    raise ProtocolError(f"{len(fds)} descriptors passed, at most {max_fds} expected")
                if not data:
                    return None, fds
                self._buf += data
            return line, fds
        except BaseException:
            for fd in fds:
                os.close(fd)
            raise

    def has_line(self) -> bool:
        """A whole line was received and not returned yet (half a line does not count)."""
        return b"\n" in self._buf

    def take_buffered(self) -> bytes:
        """What was received but not returned as a line yet (the buffer is emptied)."""
        data = bytes(self._buf)
        self._buf.clear()
        return data
