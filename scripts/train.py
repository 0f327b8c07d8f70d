#!/usr/bin/env python
"""Train a CHIP stage: ``python scripts/train.py stage=1 expert=trashcan [num_envs=… max_iterations=…
device=cpu|cuda seed=… resume=PATH corpus=PATH]`` (schema: ``chip.stages.config.TrainConfig``).
Expected errors (bad config, corpus, clip or checkpoint) print one line ``error: ...`` and exit 1
(``HYDRA_FULL_ERROR=1`` shows the traceback); SIGINT/SIGTERM save a checkpoint and exit 130/143.
"""

import sys

import hydra
from omegaconf import DictConfig

from chip import CONFIGS_DIR
from chip.stages.config import register_configs
from chip.stages.stage2_config import register_stage2_configs
from chip.stages.stage3_config import register_stage3_configs

register_configs()
register_stage2_configs()
register_stage3_configs()
# ``stage=2`` / ``stage=3`` have their own schemas (chip.stages.config.Stage2Config, chip.stages.stage3_config);
# every other stage uses configs/train.yaml
STAGE_CONFIGS = {"stage=2": "train_stage2", "stage=3": "train_stage3"}
CONFIG_NAME = next((STAGE_CONFIGS[a] for a in sys.argv[1:] if a in STAGE_CONFIGS), "train")


@hydra.main(version_base="1.3", config_path=str(CONFIGS_DIR), config_name=CONFIG_NAME)
def main(cfg: DictConfig) -> None:
    from chip.stages import run_cli

    run_cli(cfg, "train")


if __name__ == "__main__":
    main()
