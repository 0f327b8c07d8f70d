"""Learning algorithms (rsl-rl based): ``ChipPPO`` (Stage I); distillation and prior-regularised PPO later."""

from chip.algorithms.ppo import ChipPPO

__all__ = ["ChipPPO"]
