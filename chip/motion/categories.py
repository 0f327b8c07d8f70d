"""The one category table: each motion category's object asset, scene flag, default source weight and expert.

Every other category fact (``CATEGORIES`` ids, ``CATEGORY_OBJECT``, ``HAS_OBJECT``, ``SOURCE_WEIGHTS``,
the Stage-I ``EXPERTS``) is derived from ``CATEGORY_TABLE`` here; add a category by adding one row.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Category:
    """One motion category (an expert group of the paper's data table)."""

    name: str
    object_asset: str | None  # the clip's object asset id (chip.assets.objects), None without an object
    scene: bool  # clips live in a furnished room (chip.assets.scenes)
    source_weight: float  # default sampling weight of the category's source (paper; objects share 0.45)
    expert: str  # the Stage-I expert that imitates it (paper supplement, "Expert Assignment")


# Row order is the category id used by the motion library (``clip_category``, ``MotionFrame.category``).
CATEGORY_TABLE: tuple[Category, ...] = (
    Category("locomotion", None, False, 0.05, "locomotion"),
    Category("box_transport", "box", False, 0.05, "locomotion"),
    Category("scene", None, True, 0.45, "hsi"),
    Category("trashcan", "trashcan", False, 0.45 / 4, "trashcan"),
    Category("plasticbox", "plasticbox", False, 0.45 / 4, "plasticbox"),
    Category("largetable", "largetable", False, 0.45 / 4, "largetable"),
    Category("woodchair", "woodchair", False, 0.45 / 4, "woodchair"),
)

CATEGORIES: tuple[str, ...] = tuple(c.name for c in CATEGORY_TABLE)
CATEGORY_OBJECT: dict[str, str] = {c.name: c.object_asset for c in CATEGORY_TABLE if c.object_asset}
OBJECT_CATEGORY: dict[str, str] = {a: c for c, a in CATEGORY_OBJECT.items()}  # asset id -> category
HAS_OBJECT: dict[str, bool] = {c.name: c.object_asset is not None for c in CATEGORY_TABLE}
HAS_SCENE: dict[str, bool] = {c.name: c.scene for c in CATEGORY_TABLE}
SOURCE_WEIGHTS: dict[str, float] = {c.name: c.source_weight for c in CATEGORY_TABLE}
# Stage-I experts in first-appearance order -> the categories each imitates
EXPERTS: dict[str, tuple[str, ...]] = {
    e: tuple(c.name for c in CATEGORY_TABLE if c.expert == e) for e in dict.fromkeys(c.expert for c in CATEGORY_TABLE)
}


def category_index(name: str) -> int:
    """Integer id of category ``name``; raises ``KeyError`` listing the valid names."""
    if name not in CATEGORIES:
        raise KeyError(f"unknown motion category {name!r}; expected one of {list(CATEGORIES)}")
    return CATEGORIES.index(name)


def get_category(name: str) -> Category:
    """The table row of category ``name``; raises ``KeyError`` listing the valid names."""
    return CATEGORY_TABLE[category_index(name)]


def expert_categories(name: str) -> tuple[str, ...]:
    """Motion categories of expert ``name``; an unknown name raises listing the available experts."""
    if name not in EXPERTS:
        raise KeyError(f"unknown expert {name!r}; available experts: {sorted(EXPERTS)}")
    return EXPERTS[name]
