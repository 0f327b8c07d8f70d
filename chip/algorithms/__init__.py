"""Learning algorithms: ``ChipPPO`` (Stage I, rsl-rl based) and ``distillation`` (Stage II); no env or sim imports."""

from chip.algorithms.ppo import ChipPPO

__all__ = ["ChipPPO"]
