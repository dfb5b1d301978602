"""Robot definitions and their runtime.

Definition layer (checked when the class is created): ``Robot``, ``Link``, ``Joint``,
``Limits``, ``Actuator`` / ``Controller`` / ``Sensor`` (component bases that double as
definition nodes), ``Command``, ``CommandHandler``, ``Arm`` / ``Disarm``, ``State``,
``Result``, ``Settings``. Runtime: ``MyRobot.start()`` builds the supervision tree and
registers with the safety controller, offering it the flagged arm/disarm commands to
launch (the routing policy is the safety layer's, ``beambots.safety._routing``).
"""

from ._audit import RegistrationAudit as RegistrationAudit
from ._commands import Arm as Arm
from ._commands import Command as Command
from ._commands import CommandContext as CommandContext
from ._commands import CommandHandler as CommandHandler
from ._commands import Disarm as Disarm
from ._commands import Result as Result
from ._commands import State as State
from ._components import Actuator as Actuator
from ._components import Component as Component
from ._components import ComponentContext as ComponentContext
from ._components import ComponentDef as ComponentDef
from ._components import Controller as Controller
from ._components import Sensor as Sensor
from ._definition import RobotDefinition as RobotDefinition
from ._handles import CommandHandle as CommandHandle
from ._robot import OPERATIONAL_TOPIC as OPERATIONAL_TOPIC
from ._robot import OperationalTransition as OperationalTransition
from ._robot import Robot as Robot
from ._settings import Settings as Settings
from ._topology import Joint as Joint
from ._topology import JointDef as JointDef
from ._topology import Limits as Limits
from ._topology import Link as Link

__all__ = ["Arm", "Command", "CommandContext", "CommandHandler", "Disarm", "Result", "State", "Actuator",
           "Component", "ComponentContext", "ComponentDef", "Controller", "Sensor", "RobotDefinition",
           "CommandHandle", "OPERATIONAL_TOPIC", "OperationalTransition", "RegistrationAudit", "Robot", "Settings",
           "Joint", "JointDef", "Limits", "Link"]
