#!/usr/bin/env python
"""Evaluate a CHIP checkpoint: ``python scripts/eval.py stage=1 expert=NAME checkpoint=PATH [num_episodes=…
video=true device=…]`` (schema: ``chip.utils.config.EvalConfig``); writes a JSON report.
Expected errors (bad config, corpus, clip or checkpoint) print one line ``error: ...`` and exit 1
(``HYDRA_FULL_ERROR=1`` shows the traceback).
"""

import sys

import hydra
from omegaconf import DictConfig

from chip import CONFIGS_DIR
from chip.utils.config import register_configs

register_configs()
# ``stage=2`` has its own schema (chip.utils.config.Stage2EvalConfig); every other stage uses configs/eval.yaml
CONFIG_NAME = "eval_stage2" if "stage=2" in sys.argv[1:] else "eval"


@hydra.main(version_base="1.3", config_path=str(CONFIGS_DIR), config_name=CONFIG_NAME)
def main(cfg: DictConfig) -> None:
    from chip.stages import run_cli

    run_cli(cfg, "eval")


if __name__ == "__main__":
    main()
