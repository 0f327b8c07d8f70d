"""Every ``kind`` a CHIP file carries (the ``kind`` field of a checkpoint or JSON report, ``chip.utils.checkpoint``),
in one place below policies, stages, baselines and the pipeline, so that a reader and a writer never disagree.

Checkpoints: ``STAGE1_KIND`` (``model_*.pt`` and the policy-only ``policy.pt`` of ``chip.stages.stage1``),
``STAGE2_KIND``, ``STAGE3_KIND``, ``BASELINE_KINDS`` (one per baseline method, ``chip.baselines``). Eval
reports: ``STAGE1_EVAL_KIND``, ``STAGE2_EVAL_KIND``, ``STAGE3_EVAL_KIND``. ``VIDEO_KIND``: MP4 / GIF files,
recognised by their magic bytes.
"""

STAGE1_KIND = "chip.stage1"
STAGE2_KIND = "chip.stage2"
STAGE3_KIND = "chip.stage3"
BASELINE_KINDS = {m: f"chip.baseline.{m}" for m in ("tokenhsi", "maskedmimic")}

STAGE1_EVAL_KIND = "chip.eval.stage1"
STAGE2_EVAL_KIND = "chip.eval.stage2"
STAGE3_EVAL_KIND = "chip.eval.stage3"

VIDEO_KIND = "video"  # = chip.utils.checkpoint.VIDEO_KIND (its written_kind recognises MP4 / GIF by their magic bytes)
