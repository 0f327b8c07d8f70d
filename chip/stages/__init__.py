"""Training stages, one module each; ``run`` dispatches the CLI on the plain-int ``stage`` field."""

from __future__ import annotations

ALL_STAGES = (1, 2, 3)


def run(cfg, mode: str):
    """Run ``mode`` ('train' or 'eval') of stage ``cfg.stage``."""
    stage = cfg.stage
    if stage == "baseline" or (stage == 3 and mode == "eval" and _baseline_checkpoint(cfg)):
        # TokenHSI-/MaskedMimic-style; their eval is the Stage-III evaluator (chip.baselines.stage.evaluate)
        from chip.baselines import stage as module
    elif stage not in ALL_STAGES:
        raise ValueError(f"unknown stage={stage!r}; valid stages: {list(ALL_STAGES)}")
    elif stage == 3:
        from chip.stages import stage3 as module
    elif stage == 2:
        from chip.stages import stage2 as module
    else:
        from chip.stages import stage1 as module

    if mode == "train":
        return module.train(cfg)
    if mode == "eval":
        return module.evaluate(cfg)
    raise ValueError(f"unknown mode {mode!r}; expected 'train' or 'eval'")


def _baseline_checkpoint(cfg) -> bool:
    from chip.baselines import baseline_method

    checkpoint = getattr(cfg, "checkpoint", None)  # a DictConfig or any namespace (missing: None)
    return bool(checkpoint) and baseline_method(checkpoint) is not None


def run_cli(cfg, mode: str) -> None:
    """``run`` for ``scripts/train.py`` / ``scripts/eval.py``: an expected error (bad config, corpus, clip,
    checkpoint; a non-finite training loss) prints one line ``error: ...`` and exits 1 (``HYDRA_FULL_ERROR=1``
    re-raises it); an interrupted
    training exits 130 (SIGINT) / 143 (SIGTERM) after its checkpoint is saved."""
    import os
    import sys

    from chip.stages.run_control import USER_ERRORS, TrainingInterrupted

    try:
        run(cfg, mode)
    except TrainingInterrupted as e:
        print(f"[train] {e}", file=sys.stderr)
        sys.exit(e.exit_code)
    except USER_ERRORS as e:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
