"""Policies that eval, distillation and post-training act through: ``Policy`` (one Stage-I expert loaded
from its checkpoint, no env needed) and ``ExpertMixture`` (per-env routing to each clip category's expert).
Stage II/III: ``skill.StudentPolicy`` and ``skill_token.SkillTokenPolicy`` (token head + frozen decoder: the
prior acting alone, and what Stage III trains and evaluates), imported from their modules (they load the models)."""

from chip.policies.mixture import ExpertMixture
from chip.policies.policy import Policy

__all__ = ["ExpertMixture", "Policy"]
