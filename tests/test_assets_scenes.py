"""Procedural rooms: ids, determinism, box budget, declared narrow gaps, height map, padding, spawn points."""

from __future__ import annotations

import numpy as np
import pytest

from chip.assets.scenes import (
    GAP_RANGE,
    MAX_SCENE_BOXES,
    SCENE_IDS_HELDOUT,
    SCENE_IDS_TRAIN,
    SceneLayout,
    get_scene,
    make_scene,
    to_arrays,
)

ALL = SCENE_IDS_TRAIN + SCENE_IDS_HELDOUT


def test_ids_train_heldout_disjoint_and_counts():
    assert len(SCENE_IDS_TRAIN) >= 40 and len(SCENE_IDS_HELDOUT) >= 10
    assert not set(SCENE_IDS_TRAIN) & set(SCENE_IDS_HELDOUT)
    with pytest.raises(KeyError, match="room_%03d"):
        get_scene("kitchen")


def test_deterministic_by_seed():
    a, b, c = make_scene(5), make_scene(5), make_scene(6)
    for f in ("box_pos", "box_half", "box_yaw", "gaps"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert a.box_kind == b.box_kind
    assert a.num_boxes != c.num_boxes or not np.allclose(a.box_pos, c.box_pos)


def test_box_budget_room_extent_and_floor():
    for sid in ALL:
        s = get_scene(sid)
        assert 6 <= s.num_boxes <= MAX_SCENE_BOXES
        assert np.allclose(s.box_pos[:, 2], s.box_half[:, 2])  # boxes stand on the floor z = 0
        c, si = np.abs(np.cos(s.box_yaw)), np.abs(np.sin(s.box_yaw))
        ext_x = c * s.box_half[:, 0] + si * s.box_half[:, 1]
        ext_y = si * s.box_half[:, 0] + c * s.box_half[:, 1]
        assert np.all(np.abs(s.box_pos[:, 0]) + ext_x <= 4.0) and np.all(np.abs(s.box_pos[:, 1]) + ext_y <= 4.0)
        assert s.box_kind.count("wall") == 4 and "partition" in s.box_kind


def test_gaps_have_declared_widths():
    """Along each gap's line, the floor is free inside the declared width and blocked just beyond it."""
    for sid in ALL:
        s = get_scene(sid)
        assert len(s.gaps) >= 1
        for cx, cy, width, nx, ny in s.gaps:
            assert GAP_RANGE[0] <= width <= GAP_RANGE[1]
            along = np.array([-ny, nx])
            u_in = np.linspace(-width / 2 + 0.002, width / 2 - 0.002, 50)
            inside = np.array([cx, cy]) + u_in[:, None] * along
            assert np.all(s.height_at(inside) == 0.0), sid
            edges = np.array([cx, cy]) + np.array([[-1], [1]]) * (width / 2 + 0.01) * along
            assert np.all(s.height_at(edges) > 0.5), sid


def test_height_at_matches_hand_computation_for_a_rotated_box():
    lay = SceneLayout(
        "t",
        np.array([[1.0, 0.0, 0.4]]),
        np.array([[0.5, 0.1, 0.4]]),
        np.array([np.pi / 2]),  # long side along y after rotation
        ("table",),
        np.zeros((0, 5)),
        np.array([3.0, 3.0]),
    )
    pts = np.array([[1.0, 0.45], [1.0, 0.55], [1.08, 0.0], [1.12, 0.0], [0.0, 0.0]])
    assert np.allclose(lay.height_at(pts), [0.8, 0.0, 0.8, 0.0, 0.0])


def test_to_arrays_pads_with_invalid_slots():
    layouts = [get_scene("room_000"), get_scene("room_001")]
    pos, half, yaw, valid = to_arrays(layouts, MAX_SCENE_BOXES)
    assert pos.shape == (2, 32, 3) and half.shape == (2, 32, 3) and yaw.shape == (2, 32) and valid.dtype == bool
    for i, lay in enumerate(layouts):
        assert valid[i].sum() == lay.num_boxes and valid[i, : lay.num_boxes].all()
        assert np.array_equal(pos[i, : lay.num_boxes], lay.box_pos)
        assert np.all(half[i, ~valid[i]] == 0.0) and np.all(pos[i, ~valid[i], 2] < -1.0)
    with pytest.raises(ValueError, match="exceed max_boxes"):
        to_arrays(layouts, 3)


def test_spawn_points_are_free_and_deterministic():
    s = get_scene("room_042")
    pts = s.spawn_points(64, seed=1, clearance=0.45)
    assert np.array_equal(pts, s.spawn_points(64, seed=1, clearance=0.45))
    assert np.all(s.height_at(pts) == 0.0)
    # analytic distance from each point to every box footprint >= clearance - one and a half grid cells
    d = pts[:, None, :] - s.box_pos[None, :, :2]  # (N, K, 2)
    c, si = np.cos(s.box_yaw), np.sin(s.box_yaw)
    local = np.stack([c * d[..., 0] + si * d[..., 1], -si * d[..., 0] + c * d[..., 1]], -1)
    dist = np.linalg.norm(np.maximum(np.abs(local) - s.box_half[None, :, :2], 0.0), axis=-1)
    assert dist.min() >= 0.45 - 0.075
