"""Moved to ``chip.envs.history`` (the core's ``history_length``); kept as an alias for ``chip/eval/skills.py``."""

from chip.envs.history import FrameHistory, push_frame

__all__ = ["FrameHistory", "push_frame"]
