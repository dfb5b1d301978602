"""beambots: a formally checked safety layer for Python robots.

Layout (data flows top to bottom, DESIGN.md "Layers"):

- ``spec/safety.toml`` → ``beambots.spec`` (strict loader, model) → ``proofs/`` (z3)
  and ``generator/`` (jinja2) → ``beambots._generated`` (the table-driven machine);
- ``beambots.safety``: the SafetyController (state per robot, disarm executor, registry);
- ``beambots.supervision``: OTP-style supervisors with restart budgets;
- ``beambots.robot``: the Robot DSL, definition checks, runtime and command routing;
- ``beambots.pubsub``: hierarchical topics, non-blocking publish;
- ``beambots.hardware``: PCA9685 (smbus2), Dynamixel 2.0/1.0 and Feetech (pyserial), GPIO
  (gpiozero, gpiod), CAN (python-can), heartbeat, e-stop;
- ``beambots.guardian`` / ``beambots.journal``: disarm from another process, a crash-proof record;
- ``beambots.console`` / ``beambots.mcp_server``: the live web console and the MCP server,
  two more callers of the operator socket (extras ``console`` and ``mcp``);
- ``beambots.testing``: simulators and fakes for robot builders' own tests;
- ``beambots.fleet``: robots on an MQTT broker (VDA 5050): fleet e-stop, network deadman;
- ``beambots.cli``: the ``beambots`` command; ``beambots.operator``: the operator socket;
- ``beambots._sockets``: Unix-socket helpers shared by the operator socket and the guardian.

The names below are the public surface; tests outside this repo call them.
"""

from . import safety as safety
from .robot import Actuator as Actuator
from .robot import Command as Command
from .robot import CommandHandler as CommandHandler
from .robot import Controller as Controller
from .robot import Joint as Joint
from .robot import Limits as Limits
from .robot import Link as Link
from .robot import Result as Result
from .robot import Robot as Robot
from .robot import Sensor as Sensor
from .robot import Settings as Settings
from .robot import State as State
from .safety import SafetyController as SafetyController
from .safety import SafetyState as SafetyState

__version__ = "0.1.0"

__all__ = ["safety", "Actuator", "Command", "CommandHandler", "Controller", "Joint", "Limits", "Link",
           "Result", "Robot", "Sensor", "Settings", "State", "SafetyController", "SafetyState"]
