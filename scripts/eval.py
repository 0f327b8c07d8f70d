#!/usr/bin/env python
"""Evaluate a CHIP checkpoint: ``python scripts/eval.py stage=1 expert=NAME checkpoint=PATH [num_episodes=…
video=true device=…]`` (schema: ``chip.utils.config.EvalConfig``); writes a JSON report."""

import hydra
from omegaconf import DictConfig

from chip import CONFIGS_DIR
from chip.utils.config import register_configs

register_configs()


@hydra.main(version_base="1.3", config_path=str(CONFIGS_DIR), config_name="eval")
def main(cfg: DictConfig) -> None:
    from chip.stages import run

    run(cfg, "eval")


if __name__ == "__main__":
    main()
