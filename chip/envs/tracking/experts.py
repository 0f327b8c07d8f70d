"""Stage-I experts and the motion categories each one imitates (paper supplement, "Expert Assignment")."""

from __future__ import annotations

from chip.motion.categories import CATEGORIES

EXPERTS: dict[str, tuple[str, ...]] = {
    "locomotion": ("locomotion", "box_transport"),
    "hsi": ("scene",),
    "trashcan": ("trashcan",),
    "plasticbox": ("plasticbox",),
    "largetable": ("largetable",),
    "woodchair": ("woodchair",),
}
assert all(c in CATEGORIES for cats in EXPERTS.values() for c in cats)


def expert_categories(name: str) -> tuple[str, ...]:
    """Motion categories of expert ``name``; an unknown name raises listing the available experts."""
    if name not in EXPERTS:
        raise KeyError(f"unknown expert {name!r}; available experts: {sorted(EXPERTS)}")
    return EXPERTS[name]
