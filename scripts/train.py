#!/usr/bin/env python
"""Train a CHIP stage: ``python scripts/train.py stage=1 expert=trashcan [num_envs=… max_iterations=…
device=cpu|cuda seed=… resume=PATH corpus=PATH]`` (schemas: ``chip.stages.config.TrainConfig``, ``Stage2Config``,
``chip.stages.stage3_config.Stage3Config``; ``stage=`` picks the stage's config, ``task=`` alone means stage 3).
Every user error (an unknown stage, expert, task or field, a bad value, corpus, clip, checkpoint or run_dir, an
unquoted path with spaces) prints one line ``error: ...`` and exits 1 (``chip.stages.cli``;
``HYDRA_FULL_ERROR=1`` shows Hydra's report and the traceback); SIGINT/SIGTERM save a checkpoint and exit 130/143.
"""

import os
import sys

if __name__ == "__main__":
    try:  # SIGINT during the imports or the setup: one line, exit 130 (HYDRA_FULL_ERROR=1: the traceback)
        from chip.stages.cli import main

        main("train", sys.argv[1:])
    except KeyboardInterrupt:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        for bar in list(getattr(getattr(sys.modules.get("tqdm"), "tqdm", None), "_instances", ())):
            bar.close()  # an open progress bar ends its line first: the error is a line of its own
        print("error: interrupted (SIGINT); before training started; no checkpoint written", file=sys.stderr)
        sys.exit(130)
