"""Deprecated alias: the experts live in ``chip.motion.categories`` (import them from there)."""
from chip.motion.categories import EXPERTS, expert_categories  # noqa: F401
