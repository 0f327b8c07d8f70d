"""The Stage-II training CLI schema: ``chip.stages.config.Stage2Config`` plus the fields issue 19 added.

Kept apart because ``chip/stages/config.py`` belongs to another module owner; once these fields move into
``Stage2Config`` this subclass can go (``configs/train_stage2.yaml`` then names ``train_stage2_schema`` again).
"""

from __future__ import annotations

from dataclasses import dataclass

from hydra.core.config_store import ConfigStore

from chip.stages.config import Stage2Config


@dataclass
class Stage2TrainConfig(Stage2Config):
    """``Stage2Config`` with ``num_envs=0`` = auto (4096 on CUDA, 64 on the CPU, as Stage I) and
    ``allow_missing_experts``: distil even when the corpus holds categories whose expert is not in ``experts=``
    (default: refuse, naming them)."""

    num_envs: int = 0
    allow_missing_experts: bool = False


def register_stage2_configs() -> None:
    ConfigStore.instance().store(name="train_stage2_cli_schema", node=Stage2TrainConfig)
