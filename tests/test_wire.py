"""The operator socket and the guardian read lines by the same strict rules."""

from __future__ import annotations

import pytest

from beambots import operator
from beambots._wire import NAME, loads_line
from beambots.guardian._protocol import TO_GUARDIAN, ProtocolError, decode


@pytest.mark.parametrize("line, why", [
    (b'{"a": 1, "a": 2}', "duplicate key 'a'"),
    (b'{"a": {"b": 1, "b": 1}}', "duplicate key 'b'"),
    (b"[" * 40 + b"]" * 40, "nested 40 levels deep"),
    (b'{"a": NaN}', "NaN is not JSON"),
    (b"\xff", "not UTF-8"),
])
def test_the_shared_reader_refuses(line, why):
    with pytest.raises(ValueError, match=why):
        loads_line(line, max_depth=32)


def test_both_peers_refuse_a_duplicate_key():
    with pytest.raises(ValueError, match="duplicate key 'robot'"):
        operator.parse_request(b'{"op": "arm", "robot": "a", "robot": "b"}')
    with pytest.raises(ProtocolError, match="duplicate key 'seq'"):
        decode(b'{"type": "heartbeat", "seq": 1, "seq": 2}', TO_GUARDIAN["control"])


def test_both_peers_refuse_deep_nesting_before_parsing():
    deep = b'{"op": "status", "x": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    with pytest.raises(ValueError, match="nested"):
        operator.parse_request(deep)
    with pytest.raises(ProtocolError, match="nested"):
        decode(b'{"type": "heartbeat", "seq": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", TO_GUARDIAN["control"])


def test_one_name_rule():
    assert operator.NAME_RE is NAME
    assert NAME.fullmatch("my_bot") and not NAME.fullmatch("../x") and not NAME.fullmatch("")
