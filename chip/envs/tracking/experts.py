"""Stage-I experts and the motion categories each one imitates: a view of ``chip.motion.categories``."""

from __future__ import annotations

from chip.motion.categories import EXPERTS, expert_categories

__all__ = ["EXPERTS", "expert_categories"]
