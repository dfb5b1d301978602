"""The VDA 5050 messages on their own: shapes against the schemas, headers, parsing."""

from __future__ import annotations

import json

import pytest
from fleet_helpers import TIMESTAMP, validate

from beambots.fleet import _messages as m


def snap(**kw: object) -> m.Snapshot:
    base = dict(safety_state="armed", operational_state="idle", in_fault=False,
                last_causes={"arm": "api", "disarm": None, "state": "api", "acknowledged": None},
                guardian=None, hold=None, connected_since=m.timestamp(), deadman=2.0)
    base.update(kw)
    return m.Snapshot(**base)  # type: ignore[arg-type]


def test_timestamp_is_iso_utc_with_milliseconds() -> None:
    assert m.timestamp(0.0) == "1970-01-01T00:00:00.000Z"
    assert m.timestamp(1.9999) == "1970-01-01T00:00:01.999Z"
    assert TIMESTAMP.fullmatch(m.timestamp())


def test_header_ids_count_per_topic_and_wrap() -> None:
    h = m.Headers("acme", "arm-7")
    assert [h.take("state")["headerId"] for _ in range(3)] == [0, 1, 2]
    assert h.take("connection")["headerId"] == 0
    h._next["state"] = 2**32 - 1
    assert h.take("state")["headerId"] == 2**32 - 1 and h.take("state")["headerId"] == 0


def test_every_shape_validates() -> None:
    h = m.Headers("acme", "arm-7")
    validate("connection", m.connection(h.take("connection"), m.CONNECTION_BROKEN))
    actions = [m.ActionRecord("a1", m.ARM, m.FINISHED, "ok"),
               m.ActionRecord("a2", m.DISARM, m.FAILED, "already_disarmed", "already_disarmed: no")]
    hw = [m.hardware_error(("base", "j1"), "overheat", 0.0)]
    bad = [m.invalid_instant_action("unknown actionType 'fly'", "a3"), m.invalid_instant_action("not JSON", None)]
    for s in (snap(), snap(safety_state="error", in_fault=True),
              snap(hold={"operator": "ann", "reason": "r", "actionId": "x", "since": m.timestamp()})):
        msg = m.state(h.take("state"), s, actions, hw, bad)
        validate("state", msg)
    fatal = m.state(h.take("state"), snap(safety_state="error", in_fault=True), [], [], [])
    assert [e["errorLevel"] for e in fatal["errors"]] == ["FATAL"]
    held = m.state(h.take("state"), snap(hold={"operator": "ann"}), [], [], [])
    assert held["safetyState"]["activeEmergencyStop"] == "REMOTE"
    validate("factsheet", m.factsheet(h.take("factsheet"), series="x.Arm", description="An arm", state_interval=30.0))
    validate("instantActions", m.instant_actions(h.take("instantActions"),
                                                 [m.action(m.FORCE_DISARM, "a9", operator="ann", reason="ok")]))


def _msg(actions: object, **header: object) -> bytes:
    h = {"headerId": 1, "timestamp": m.timestamp(), "version": "3.0.0", "manufacturer": "acme",
         "serialNumber": "arm-7", "actions": actions}
    h.update(header)
    return json.dumps(h).encode()


@pytest.mark.parametrize("payload, words", [
    (b"{nope", "not JSON"),
    (b"[1]", "expected a JSON object"),
    (_msg([], headerId="1"), "headerId"),
    (_msg([], serialNumber="arm-8"), "addressed to acme/arm-8"),
    (_msg({}), "'actions' missing or not a list"),
    (b" " * (m.MAX_PAYLOAD + 1), "larger than"),
])
def test_unusable_messages_are_refused_with_a_reason(payload: bytes, words: str) -> None:
    with pytest.raises(m.MessageError, match=words):
        m.parse_instant_actions(payload, manufacturer="acme", serial="arm-7", known=m.ROBOT_ACTIONS)


def test_each_action_is_judged_alone() -> None:
    ok = m.action(m.ARM, "a1")
    _, parsed = m.parse_instant_actions(_msg([
        ok, "x", {"actionType": m.ARM, "blockingType": "NONE"},
        {"actionId": "a2", "actionType": m.ARM, "blockingType": "HARD"},
        {"actionId": "a3", "actionType": "fly", "blockingType": "NONE"},
        m.action(m.FORCE_DISARM, "a4", operator="ann"),
        m.action(m.FORCE_DISARM, "a5", operator="ann", reason=" "),
        {"actionId": "a6", "actionType": m.ARM, "blockingType": "NONE", "actionParameters": [{"key": "k"}]},
        m.action(m.FORCE_DISARM, "a7", operator="ann", reason="checked"),
    ]), manufacturer="acme", serial="arm-7", known=m.ROBOT_ACTIONS)
    codes = [(p.action_id, p.error[0] if p.error else None) for p in parsed]
    assert codes == [("a1", None), (None, m.INVALID_ACTION), (None, m.INVALID_ACTION), ("a2", m.INVALID_ACTION),
                     ("a3", m.UNKNOWN_ACTION), ("a4", m.MISSING_PARAMETER), ("a5", m.MISSING_PARAMETER),
                     ("a6", m.INVALID_ACTION), ("a7", None)]
    assert parsed[-1].parameters == {"operator": "ann", "reason": "checked"}
