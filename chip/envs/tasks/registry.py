"""Stage-III tasks registered by name: a task is one ``TaskCommand`` subclass with its typed ``TaskConfig``
(goals, rewards, terminations, success metric, table column: its defaults, in one place), plus one file
``configs/task/<name>.yaml`` that selects it.

``@register_task("name", NameConfig)`` on the command class registers it and stores Hydra's config node
``task_cfg/<name>`` (``task_config_node``), which the yaml selects; ``task_class(name)`` finds it (the
built-in tasks are imported explicitly on first use, so a lookup never depends on what was imported before).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from chip.envs.term_config import TermConfig

BUILTIN_TASK_MODULES = ("chip.envs.tasks.navigation", "chip.envs.tasks.relocation", "chip.envs.tasks.compositional")
_TASKS: dict[str, type] = {}


@dataclass
class TaskConfig:
    """What every task declares. ``rewards``/``terminations``: its terms (``chip.envs.tasks.terms``) with weights."""

    episode_length_s: float = 10.0
    hold_s: float = 2.5  # a relocation phase's success: the object within success_radius for this long
    rewards: dict[str, TermConfig] = field(default_factory=dict)
    terminations: dict[str, TermConfig] = field(default_factory=dict)
    table_column: str = ""  # its column group in the paper's Table 1 (the eval's markdown row)
    report_collisions: bool = True  # the table shows Coll. (tasks whose success needs walking among furniture)
    # context modalities the task refuses to run without: Stage III refuses a prior that never trained one of
    # them (any other untrained modality is masked, δ = 0, with one line; chip.stages.stage3)
    required_modalities: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        from chip.context.schema import MODALITIES

        bad = [m for m in self.required_modalities if m not in MODALITIES]
        if bad:
            raise ValueError(f"task_cfg.required_modalities: {bad} are not modalities; expected some of {MODALITIES}")
        if not self.episode_length_s > 0:
            raise ValueError(f"task_cfg.episode_length_s={self.episode_length_s}: expected > 0 seconds")
        if not self.hold_s >= 0:
            raise ValueError(f"task_cfg.hold_s={self.hold_s}: expected >= 0 seconds")


def register_task(name: str, config_cls: type[TaskConfig]):
    """Class decorator: register a ``TaskCommand`` subclass as task ``name`` with its config class."""

    def deco(cls):
        if name in _TASKS and _TASKS[name] is not cls:
            raise ValueError(f"task {name!r} is registered twice ({_TASKS[name].__qualname__}, {cls.__qualname__})")
        cls.name, cls.config_cls = name, config_cls
        _TASKS[name] = cls
        from hydra.core.config_store import ConfigStore

        ConfigStore.instance().store(group="task_cfg", name=name, node=task_config_node(config_cls))
        return cls

    return deco


def task_config_node(config_cls: type[TaskConfig]):
    """The ``task_cfg`` node of a task: its config's fields and types (Hydra checks ``task_cfg.x=``) with
    every value unset (``???``), so that it holds only what is set: the defaults stay the dataclass's and a
    checkpoint's saved ``task_cfg`` is not overridden by them (``task_config`` merges only what is set)."""
    from omegaconf import MISSING, OmegaConf

    node = OmegaConf.structured(config_cls)
    for key in node:
        node[key] = MISSING
    return node


def _load_builtin() -> None:
    for module in BUILTIN_TASK_MODULES:
        importlib.import_module(module)


def task_names() -> tuple[str, ...]:
    _load_builtin()
    return tuple(_TASKS)


def task_class(name: str):
    """The command class registered as ``name``; ``ValueError`` naming the registered tasks."""
    _load_builtin()
    if name not in _TASKS:
        raise ValueError(
            f"task={name!r}; expected one of {list(_TASKS)} (a task registers with "
            "chip.envs.tasks.registry.register_task and has a file configs/task/<name>.yaml)"
        )
    return _TASKS[name]


def task_config(name: str, overrides: dict | None = None) -> TaskConfig:
    """The typed config of task ``name``: its defaults with ``overrides`` (``task_cfg.*``) merged and checked."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    cls = task_class(name).config_cls
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(cls), overrides or {}))
    except (OmegaConfBaseException, ValueError) as e:
        raise ValueError(f"task_cfg of task={name!r} ({cls.__name__}): {str(e).splitlines()[0]}") from None
