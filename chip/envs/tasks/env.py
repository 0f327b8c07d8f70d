"""A Stage-III task env: the env core with a registered task's command, its terms and, for a skill-token policy,
the ``proprio_history`` and ``context`` observation groups."""

from __future__ import annotations

import copy

from chip.envs.common_terms import skill_observations
from chip.envs.core import Env
from chip.envs.tasks.config import TaskEnvConfig, resolve
from chip.envs.tasks.registry import TaskConfig, task_class, task_config


def make_task_env(
    task: str,
    cfg: TaskEnvConfig,
    num_envs: int,
    device: str = "cpu",
    seed: int = 0,
    task_cfg: TaskConfig | dict | None = None,
    context=None,
    history: int = 0,
) -> Env:
    """The env core with task ``task``'s command; ``cfg`` gets the task's defaults where it leaves them open.

    ``task_cfg``: the task's typed config (or overrides of its defaults); ``context`` = (schema, bps, prompts)
    and ``history`` > 0 add the skill-token policy's observation groups (``skill_observations``)."""
    cls = task_class(task)
    if not isinstance(task_cfg, TaskConfig):
        task_cfg = task_config(task, task_cfg)
    cfg = resolve(copy.deepcopy(cfg), task_cfg)
    for name in ("nav_distance", "reloc_distance", "comp_distance", "reloc_start_gap"):
        value = getattr(task_cfg, name, None)
        if value is not None and len(value) != 2:
            raise ValueError(f"task_cfg.{name}={list(value)}: expected [min, max] in metres")
    if context is not None:
        cfg.observations = {**cfg.observations, **skill_observations(history)}
    return Env(cfg, cls(cfg, task_cfg, seed, context), num_envs, device, seed)
