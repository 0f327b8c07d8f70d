"""Commands: what the policy is asked to do (``MotionCommand``: a reference motion; task goals in ``chip.envs.tasks``).

The interface the env core calls and the typed properties the terms read are protocols in
``chip.envs.commands.base`` (``Command``, ``TrackingCommand``, ``GoalCommand``).
"""

from chip.envs.commands.base import Command, GoalCommand, TrackingCommand, TrackingErrors
from chip.envs.commands.motion import MotionCommand

__all__ = ["Command", "GoalCommand", "MotionCommand", "TrackingCommand", "TrackingErrors"]
