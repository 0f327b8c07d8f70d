#!/usr/bin/env python
"""Train a CHIP stage: ``python scripts/train.py stage=1 expert=trashcan [num_envs=… max_iterations=…
device=cpu|cuda seed=… resume=PATH corpus=PATH]`` (schema: ``chip.utils.config.TrainConfig``)."""

import hydra
from omegaconf import DictConfig

from chip import CONFIGS_DIR
from chip.utils.config import register_configs

register_configs()


@hydra.main(version_base="1.3", config_path=str(CONFIGS_DIR), config_name="train")
def main(cfg: DictConfig) -> None:
    from chip.stages import run

    run(cfg, "train")


if __name__ == "__main__":
    main()
