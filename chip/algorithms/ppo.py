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

from dataclasses import dataclass

from rsl_rl.algorithms import PPO

from chip.models.actor_critic import ActorConfig
from chip.utils import distributed


@dataclass
class PPOConfig(ActorConfig):
    """Stage-I PPO settings (paper supplement table "Key hyperparameters for Stage I"); the actor's network
    fields first (``chip.models.actor_critic.ActorConfig``)."""

    learning_rate: float = 1.0e-3
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    weight_decay: float = 1.0e-6  # AdamW
    gamma: float = 0.99
    lam: float = 0.95
    clip_param: float = 0.2
    entropy_coef: float = 0.005
    value_loss_coef: float = 1.0
    num_steps_per_env: int = 24  # rollout horizon
    minibatch_size: int = 24576  # => num_mini_batches = max(1, num_envs * horizon // minibatch_size)
    num_learning_epochs: int = 5
    max_grad_norm: float = 1.0
    use_clipped_value_loss: bool = True
    check_for_nan: bool = False  # rsl-rl's per-step NaN check syncs the device; the sim handles bad worlds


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
