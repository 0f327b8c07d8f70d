"""Batched simulation of the G1 with objects and furniture (see ``simulator`` for the contract).

Backends: ``Simulator`` (MuJoCo-Warp; GPU, the reference) and ``MujocoSimulator`` (C MuJoCo; CPU), chosen by
``make_simulator(..., backend="auto"|"warp"|"mujoco")``.
"""

import os as _os

import warp as _wp

from chip.sim.backends import BACKENDS, make_simulator, resolve_backend
from chip.sim.builder import CONTACT_CATEGORIES, World, WorldConfig, build_world
from chip.sim.mujoco_backend import MujocoSimulator
from chip.sim.simulator import Simulator, resolve_device

if not _os.environ.get("CHIP_WARP_VERBOSE"):
    _wp.config.log_level = _wp.LOG_WARNING  # no per-module compile chatter

__all__ = [
    "CONTACT_CATEGORIES", "World", "WorldConfig", "build_world", "Simulator", "resolve_device",
    "BACKENDS", "MujocoSimulator", "make_simulator", "resolve_backend",
]  # fmt: skip
