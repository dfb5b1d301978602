"""Helpers the fleet tests share (a module of its own: ``from conftest import`` would pick up
whichever test folder's conftest was imported first)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from beambots import Actuator
from beambots.fleet import FleetClient

SCHEMAS = Path(__file__).with_name("vda5050")
WAIT = 30.0  # a bound for a loaded machine, never a timing claim
TIMESTAMP = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z")

def _validator(name: str) -> jsonschema.protocols.Validator:
    schema = json.loads((SCHEMAS / f"{name}.schema").read_text())
    cls = jsonschema.validators.validator_for(schema)
    return cls(schema, format_checker=cls.FORMAT_CHECKER)


VALIDATORS = {n: _validator(n) for n in ("connection", "state", "instantActions", "factsheet")}


def validate(topic_kind: str, msg: dict[str, Any]) -> None:
    """Validate one message against its VDA 5050 schema, and the header's timestamp form."""
    VALIDATORS[topic_kind].validate(msg)
    assert TIMESTAMP.fullmatch(msg["timestamp"]), msg["timestamp"]


USERS = {"sec1": "pw-sec1", "sec2": "pw-sec2", "op": "pw-op"}


def refused(fleet: FleetClient, robot: str, action_type: str, **parameters: str) -> str:
    """Run an action that must fail; return the robot's failure code."""
    from beambots.fleet._client import ActionFailed

    with pytest.raises(ActionFailed) as e:
        fleet.act(robot, action_type, **parameters)
    return e.value.code


class NoopServo(Actuator):
    """An actuator whose disarm does nothing: what a fleet test's robot needs to have
    a disarm callback to run (and to be armed at all)."""

    def start(self, ctx: Any) -> None:
        ctx.register_disarm({})

    @staticmethod
    def disarm(opts: Any) -> None:
        return None
