"""Batched simulation of the G1 with objects and furniture (see ``simulator`` for the contract).

Backends: ``WarpSimulator`` (MuJoCo-Warp; GPU, the reference) and ``MujocoSimulator`` (C MuJoCo; CPU), chosen by
``make_simulator(..., backend="auto"|"warp"|"mujoco")``. Neither backend is imported until it is used: the
names below resolve on first access (``__getattr__``), so a C-MuJoCo run never loads warp.
"""

from chip.sim.backends import BACKENDS, make_simulator, resolve_backend
from chip.sim.base import resolve_device
from chip.sim.builder import CONTACT_CATEGORIES, World, WorldConfig, build_world

_LAZY = {"WarpSimulator": "chip.sim.simulator", "MujocoSimulator": "chip.sim.mujoco_backend"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'chip.sim' has no attribute {name!r}")


__all__ = [
    "CONTACT_CATEGORIES",
    "World",
    "WorldConfig",
    "build_world",
    "WarpSimulator",
    "resolve_device",
    "BACKENDS",
    "MujocoSimulator",
    "make_simulator",
    "resolve_backend",
]
