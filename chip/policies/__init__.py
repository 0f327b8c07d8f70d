"""Policies that eval, distillation and post-training act through: ``Policy`` (one Stage-I expert loaded
from its checkpoint, no env needed) and ``ExpertMixture`` (per-env routing to each clip category's expert)."""

from chip.policies.mixture import ExpertMixture
from chip.policies.policy import Policy

__all__ = ["ExpertMixture", "Policy"]
