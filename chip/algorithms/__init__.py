"""Learning algorithms: ``ChipPPO`` (Stage I, rsl-rl based), ``distillation`` (Stage II), ``post_training``
(Stage III: prior-regularised PPO over skill tokens); no env or sim imports."""

from chip.algorithms.ppo import ChipPPO

__all__ = ["ChipPPO"]
