"""``ChipPPO``: rsl-rl PPO with AdamW and the paper's weight decay.

rsl-rl 5.5.1's ``PPO`` builds its optimizer from a name with the learning rate only (AdamW would get torch's
default weight decay 0.01), so ``ChipPPO`` sets the weight decay on every parameter group right after
construction. Pass the class itself as ``algorithm.class_name`` (rsl-rl resolves callables as they are);
the string ``"chip.algorithms.ppo:ChipPPO"`` works too.
"""

from __future__ import annotations

from rsl_rl.algorithms import PPO


class ChipPPO(PPO):
    """rsl-rl PPO with AdamW and an explicit weight decay (paper: AdamW, weight decay 1e-6)."""

    def __init__(self, *args, weight_decay: float = 1.0e-6, **kwargs) -> None:
        kwargs["optimizer"] = "adamw"
        super().__init__(*args, **kwargs)
        for group in self.optimizer.param_groups:
            group["weight_decay"] = weight_decay
