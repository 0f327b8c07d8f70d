#!/usr/bin/env python
"""Evaluate a CHIP checkpoint: ``python scripts/eval.py stage=1 expert=NAME checkpoint=PATH [num_episodes=…
video=true device=…]`` (schemas: ``chip.stages.config.EvalConfig``, ``Stage2EvalConfig``,
``chip.stages.stage3_config.Stage3EvalConfig``); writes a JSON report. ``task=…`` without ``stage=`` means
Stage III (``python scripts/eval.py task=compositional``).
Every user error (an unknown stage, expert, task, split, room or field, a bad value, corpus, clip, checkpoint or
output, an unquoted path with spaces) prints one line ``error: ...`` and exits 1 (``chip.stages.cli``;
``HYDRA_FULL_ERROR=1`` shows Hydra's report and the traceback).
"""

import sys

if __name__ == "__main__":
    from chip.utils.sigint import sigint_is_one_line

    with sigint_is_one_line("the eval report was not written"):  # SIGINT during the imports or the rollout
        from chip.stages.cli import main

        main("eval", sys.argv[1:])
