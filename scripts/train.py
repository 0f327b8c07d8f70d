#!/usr/bin/env python
"""Train a CHIP stage: ``python scripts/train.py stage=1 expert=trashcan [num_envs=… max_iterations=…
device=cpu|cuda seed=… resume=PATH corpus=PATH]`` (schemas: ``chip.stages.config.TrainConfig``, ``Stage2Config``,
``chip.stages.stage3_config.Stage3Config``; ``stage=`` picks the stage's config, ``task=`` alone means stage 3).
Every user error (an unknown stage, expert, task or field, a bad value, corpus, clip, checkpoint or run_dir, an
unquoted path with spaces) prints one line ``error: ...`` and exits 1 (``chip.stages.cli``;
``HYDRA_FULL_ERROR=1`` shows Hydra's report and the traceback); SIGINT/SIGTERM save a checkpoint and exit 130/143.
"""

import sys

if __name__ == "__main__":
    from chip.utils.sigint import sigint_is_one_line

    with sigint_is_one_line("before training started; no checkpoint written"):  # SIGINT during the imports or the setup
        from chip.stages.cli import main

        main("train", sys.argv[1:])
