"""Paper Sec. 4 baselines on this project's tasks, corpus, experts, context and metrics (docs/baselines.md):

``tokenhsi``     one transformer policy over proprioception, goal and context tokens, Gaussian actions over the
                 29 PD targets, PPO on the task env directly, plus an AMP discriminator over short windows of
                 robot state from the corpus (``chip.baselines.amp``, ``chip.baselines.tokenhsi``);
``maskedmimic``  a CVAE policy distilled by DAgger from the Stage-I experts, conditioned on a randomly masked set
                 of future constraints, zero-shot on the tasks (``chip.baselines.masks``,
                 ``chip.baselines.maskedmimic``).

``python scripts/train.py stage=baseline method=tokenhsi|maskedmimic task=…`` trains one (``chip.baselines.stage``);
``python scripts/eval.py task=… checkpoint=PATH`` evaluates its checkpoint with the Stage-III evaluator
(``chip.eval.tasks``); ``python scripts/tables.py`` renders Tables 1–3 (``chip.baselines.tables``).
"""

from __future__ import annotations

from chip.utils.kinds import BASELINE_KINDS

METHODS = ("tokenhsi", "maskedmimic")
KINDS = {m: BASELINE_KINDS[m] for m in METHODS}  # the checkpoint ``kind`` of each method (chip.utils.kinds)
LABELS = {"tokenhsi": "TokenHSI-style", "maskedmimic": "MaskedMimic-style"}  # their Table-1 rows


def baseline_method(path) -> str | None:
    """The method whose checkpoint ``path`` is (its ``kind``), or None for any other file."""
    from chip.utils.checkpoint import written_kind

    kind = written_kind(path) if path else None
    return next((m for m, k in KINDS.items() if k == kind), None)
