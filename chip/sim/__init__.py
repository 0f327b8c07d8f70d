"""Batched MuJoCo-Warp simulation of the G1 with objects and furniture (see ``simulator`` for the contract)."""

import warp as _wp

_wp.config.quiet = True  # no per-module compile chatter

from chip.sim.builder import CONTACT_CATEGORIES, World, WorldConfig, build_world
from chip.sim.simulator import Simulator, quat_rotate, quat_rotate_inverse, resolve_device

__all__ = [
    "CONTACT_CATEGORIES", "World", "WorldConfig", "build_world", "Simulator",
    "quat_rotate", "quat_rotate_inverse", "resolve_device",
]  # fmt: skip
