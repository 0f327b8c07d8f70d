"""Stage-III task envs: ``TaskCommand`` (navigation, relocation, compositional) on the env core, their terms
(``rewards``: pure functions; ``terms``: registered adapters), free-floor goal sampling, the policy context."""

from chip.envs.tasks.config import TASKS, TaskEnvConfig
from chip.envs.tasks.env import make_task_env

__all__ = ["TASKS", "TaskEnvConfig", "make_task_env"]
