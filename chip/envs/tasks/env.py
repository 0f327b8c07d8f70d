"""A Stage-III task env: ``Env(resolve(cfg, task), TaskCommand(task, cfg))`` with the task terms registered."""

from __future__ import annotations

import chip.envs.tasks.terms  # noqa: F401  (registers the task terms)
from chip.envs.core import Env
from chip.envs.tasks.command import TaskCommand
from chip.envs.tasks.config import TaskEnvConfig, resolve


def make_task_env(task: str, cfg: TaskEnvConfig, num_envs: int, device: str = "cpu", seed: int = 0) -> Env:
    """The env core with the ``task`` command; ``cfg`` gets the task's defaults where it leaves them open."""
    cfg = resolve(cfg, task)
    if len(cfg.nav_distance) != 2 or len(cfg.reloc_distance) != 2 or len(cfg.comp_distance) != 2:
        raise ValueError("env.nav_distance / reloc_distance / comp_distance: expected [min, max] in metres")
    return Env(cfg, TaskCommand(task, cfg, seed), num_envs, device, seed)
