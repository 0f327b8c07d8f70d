"""Motion categories (expert groups of the paper's data table) and their integer ids."""

from __future__ import annotations

# Index into this tuple is the category id used by the motion library (``clip_category``, ``MotionFrame.category``).
CATEGORIES: tuple[str, ...] = (
    "locomotion",
    "box_transport",
    "scene",
    "trashcan",
    "plasticbox",
    "largetable",
    "woodchair",
)


def category_index(name: str) -> int:
    """Integer id of category ``name``; raises ``KeyError`` listing the valid names."""
    if name not in CATEGORIES:
        raise KeyError(f"unknown motion category {name!r}; expected one of {list(CATEGORIES)}")
    return CATEGORIES.index(name)
