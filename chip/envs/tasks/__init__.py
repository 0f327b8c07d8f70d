"""Stage-III task envs: tasks registered by name (``registry``; navigation, relocation, compositional), each a
``TaskCommand`` subclass with its typed config on the env core; their terms (``rewards``: pure functions;
``terms``: the adapters their config entries hold), free-floor goal sampling, the policy's context group (its s^prop
history is
the core's ``history_length``)."""

from chip.envs.tasks.config import TaskEnvConfig
from chip.envs.tasks.env import make_task_env
from chip.envs.tasks.registry import TaskConfig, register_task, task_class, task_config, task_names

__all__ = ["TaskConfig", "TaskEnvConfig", "make_task_env", "register_task", "task_class", "task_config", "task_names"]
