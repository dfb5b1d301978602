"""The built-in command handlers: ``from beambots.commands import Arm, Disarm``."""

from .robot._commands import Arm as Arm
from .robot._commands import Disarm as Disarm

__all__ = ["Arm", "Disarm"]
