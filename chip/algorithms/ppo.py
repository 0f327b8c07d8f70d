"""``ChipPPO``: rsl-rl PPO with AdamW and the paper's weight decay, and exact multi-process statistics.

rsl-rl 5.5.1's ``PPO`` builds its optimizer from a name with the learning rate only (AdamW would get torch's
default weight decay 0.01), so ``ChipPPO`` sets the weight decay on every parameter group right after
construction. Pass the class itself as ``algorithm.class_name`` (rsl-rl resolves callables as they are);
the string ``"chip.algorithms.ppo:ChipPPO"`` works too.

Multi-process (``torchrun``, see docs/multigpu.md): rsl-rl already averages the gradients
(``reduce_parameters``), broadcasts rank 0's weights (``broadcast_parameters``), averages the KL of the adaptive
learning rate and broadcasts rank 0's rate, and all-reduces the observation-normaliser moments. ``ChipPPO`` adds
two things so that N ranks of E envs compute what one process with N·E envs computes: advantages are normalised
with the mean/std over all ranks (rsl-rl normalises per rank), and the returned losses are the mean over ranks.
"""

from __future__ import annotations

from rsl_rl.algorithms import PPO

from chip.utils import distributed


class ChipPPO(PPO):
    """rsl-rl PPO with AdamW and an explicit weight decay (paper: AdamW, weight decay 1e-6)."""

    def __init__(self, *args, weight_decay: float = 1.0e-6, **kwargs) -> None:
        kwargs["optimizer"] = "adamw"
        super().__init__(*args, **kwargs)
        for group in self.optimizer.param_groups:
            group["weight_decay"] = weight_decay

    def compute_returns(self, obs) -> None:
        """rsl-rl's returns/advantages; with several ranks the advantages are normalised over all ranks."""
        super().compute_returns(obs)
        if self.is_multi_gpu and not self.normalize_advantage_per_mini_batch:
            st = self.storage
            raw = st.returns - st.values  # rsl-rl's advantages before its per-rank normalisation
            mean, std = distributed.global_mean_std(raw)
            st.advantages = (raw - mean) / (std + 1e-8)

    def update(self) -> dict[str, float]:
        """rsl-rl's update; with several ranks the losses are averaged over the ranks (rank 0 logs them)."""
        losses = super().update()
        if self.is_multi_gpu:
            losses = distributed.all_reduce_mean(losses, self.device)
        return losses


__all__ = ["ChipPPO"]
