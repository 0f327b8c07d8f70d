"""The one category table: every derived view (ids, objects, weights, experts, generators) follows it."""

from __future__ import annotations

import pytest

from chip.assets.objects import get_object
from chip.motion import categories as cat
from chip.motion.categories import EXPERTS, expert_categories
from chip.motion.procedural.corpus import WEIGHTS
from chip.motion.procedural.generators import GENERATORS
from chip.motion.synthetic import synthetic_clip


def test_derived_views_follow_the_table():
    rows = {c.name: c for c in cat.CATEGORY_TABLE}
    assert cat.CATEGORIES == tuple(rows) and list(GENERATORS) == list(rows)
    assert sorted(c for cs in EXPERTS.values() for c in cs) == sorted(rows)  # each category has one expert
    for name, row in rows.items():
        assert name in expert_categories(row.expert) and WEIGHTS[name] == row.source_weight
        assert cat.HAS_OBJECT[name] == (row.object_asset is not None) and cat.HAS_SCENE[name] == row.scene
        clip = synthetic_clip(name)
        assert clip.object_assets == ((row.object_asset,) if row.object_asset else ())
        if row.object_asset:
            get_object(row.object_asset)  # a registered asset
            assert GENERATORS[name].keywords["asset_id"] == row.object_asset
    assert sum(WEIGHTS.values()) == pytest.approx(1.0)
    assert EXPERTS["locomotion"] == ("locomotion", "box_transport") and EXPERTS["hsi"] == ("scene",)


def test_unknown_names_list_the_choices():
    with pytest.raises(KeyError, match="available experts: .*'hsi'"):
        expert_categories("dustbin")
    with pytest.raises(KeyError, match="expected one of .*'woodchair'"):
        cat.get_category("chair")
