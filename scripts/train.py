#!/usr/bin/env python
"""Train a CHIP stage: ``python scripts/train.py stage=1 expert=trashcan [num_envs=… max_iterations=…
device=cpu|cuda seed=… resume=PATH corpus=PATH]`` (schema: ``chip.stages.config.TrainConfig``).
Expected errors (bad config, corpus, clip or checkpoint) print one line ``error: ...`` and exit 1
(``HYDRA_FULL_ERROR=1`` shows the traceback); an argument that is not ``key=value`` (an unquoted path with
spaces) is one such line; SIGINT/SIGTERM save a checkpoint and exit 130/143.
"""

import sys

from chip.utils.config import bare_argument_error

if __name__ == "__main__" and (problem := bare_argument_error(sys.argv[1:])) is not None:
    print(f"error: {problem}", file=sys.stderr)  # before Hydra (its "missing EQUAL" says nothing of quoting)
    sys.exit(1)

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from chip import CONFIGS_DIR  # noqa: E402
from chip.stages.config import register_configs  # noqa: E402
from chip.stages.stage3_config import register_stage3_configs  # noqa: E402

register_configs()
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
