#!/usr/bin/env python
"""Evaluate a CHIP checkpoint: ``python scripts/eval.py stage=1 expert=NAME checkpoint=PATH [num_episodes=…
video=true device=…]`` (schemas: ``chip.stages.config.EvalConfig``, ``Stage2EvalConfig``,
``chip.stages.stage3_config.Stage3EvalConfig``); writes a JSON report. ``task=…`` without ``stage=`` means
Stage III (``python scripts/eval.py task=compositional``).
Every user error (an unknown stage, expert, task, split, room or field, a bad value, corpus, clip, checkpoint or
output, an unquoted path with spaces) prints one line ``error: ...`` and exits 1 (``chip.stages.cli``;
``HYDRA_FULL_ERROR=1`` shows Hydra's report and the traceback).
"""

import os
import sys

if __name__ == "__main__":
    try:  # SIGINT during the imports or the rollout: one line, exit 130 (HYDRA_FULL_ERROR=1: the traceback)
        from chip.stages.cli import main

        main("eval", sys.argv[1:])
    except KeyboardInterrupt:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        for bar in list(getattr(getattr(sys.modules.get("tqdm"), "tqdm", None), "_instances", ())):
            bar.close()  # an open progress bar ends its line first: the error is a line of its own
        print("error: interrupted (SIGINT); the eval report was not written", file=sys.stderr)
        sys.exit(130)
