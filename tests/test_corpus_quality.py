"""Procedural corpus: every group passes the quality checks; clips built to violate one fail it."""

from __future__ import annotations

import numpy as np
import pytest

from chip.assets.scenes import SCENE_IDS_TRAIN, get_scene
from chip.motion.procedural import generators as gen
from chip.motion.procedural.footsteps import FOOT_Z
from chip.motion.procedural.quality import LIMITS, _balance, check_clip_quality, foot_slip

GROUPS = ("locomotion", "box_transport", "scene", "trashcan", "plasticbox", "largetable", "woodchair")


def _make(group: str, seed: int = 0):
    rng = np.random.default_rng([seed, GROUPS.index(group)])
    if group == "locomotion":
        return gen.gen_locomotion(rng, duration=8.0)
    if group == "scene":
        return gen.gen_scene(rng, legs=1)
    return gen.GENERATORS[group](rng)


@pytest.fixture(scope="module")
def clips():
    return {g: _make(g) for g in GROUPS}


@pytest.mark.parametrize("group", GROUPS)
def test_generated_clip_passes_quality(clips, group):
    clip = clips[group]
    assert clip.fps == 50.0 and clip.category == group and clip.num_frames > 100
    m = check_clip_quality(clip)
    assert m["passed"], {k: m[k] for k in m["failures"]}
    if group == "scene":
        assert clip.scene_id in SCENE_IDS_TRAIN
        gap = get_scene(clip.scene_id).gaps[0]
        t = np.argmin(np.linalg.norm(clip.root_pos[:, :2] - gap[:2], axis=1))
        assert np.linalg.norm(clip.root_pos[t, :2] - gap[:2]) < 0.2  # walks through the opening
        w, z = clip.root_quat[t, 0], clip.root_quat[t, 3]
        heading = np.array([np.cos(2 * np.arctan2(z, w)), np.sin(2 * np.arctan2(z, w))])
        assert abs(heading @ gap[3:5]) < 0.35  # ... turned sideways (facing along the wall)
    if group in ("locomotion", "scene"):
        assert clip.num_objects == 0
    else:
        assert clip.object_assets == ("box" if group == "box_transport" else group,)
        moved = np.linalg.norm(clip.object_pos[0, -1] - clip.object_pos[0, 0])
        assert moved > 0.5  # the object was transported
        still_before = clip.object_active[0].argmax()
        assert np.allclose(clip.object_pos[0, :still_before], clip.object_pos[0, 0])  # untouched until grasped


def test_generation_is_deterministic_by_seed():
    a, b = (gen.gen_locomotion(np.random.default_rng(7), duration=5.0) for _ in range(2))
    assert np.array_equal(a.joint_pos, b.joint_pos) and np.array_equal(a.root_pos, b.root_pos)
    c = gen.gen_locomotion(np.random.default_rng(8), duration=5.0)
    assert a.num_frames != c.num_frames or not np.allclose(a.root_pos, c.root_pos)


def test_skating_feet_fail(clips):
    clip = clips["locomotion"]
    t = np.arange(clip.num_frames) / clip.fps
    skate = clip.root_pos + np.stack([0.05 * t, 0 * t, 0 * t], -1)  # whole body drifts 5 cm/s, feet included
    m = check_clip_quality(clip.replace(root_pos=skate))
    assert not m["passed"] and "foot_slip_max" in m["failures"]
    assert m["foot_slip_max"] > LIMITS["foot_slip_max"]


def test_floor_penetration_fails(clips):
    clip = clips["locomotion"]
    sunk = clip.root_pos - np.array([0.0, 0.0, 0.05])
    m = check_clip_quality(clip.replace(root_pos=sunk))
    assert "floor_penetration_max" in m["failures"]
    assert m["floor_penetration_max"] == pytest.approx(0.05 - 0.0005, abs=0.004)  # sole sat 0.5 mm above z = 0


def test_joint_limit_violation_fails(clips):
    clip = clips["locomotion"]
    q = clip.joint_pos.copy()
    q[10:20, 3] = -0.3  # left knee hyper-extended (limit -0.087); a clip refuses > 0.3 rad beyond, quality > 1e-3
    m = check_clip_quality(clip.replace(joint_pos=q))
    assert "joint_limit_violation_max" in m["failures"]
    assert m["joint_limit_violation_max"] == pytest.approx(0.3 - 0.087, abs=0.01)


def test_scene_penetration_fails(clips):
    clip = clips["scene"]
    scene = get_scene(clip.scene_id)
    wall = int(np.nonzero(np.array(scene.box_kind) == "wall")[0][0])
    root = clip.root_pos.copy()
    root[:, :2] = scene.box_pos[wall, :2]  # stand inside a wall
    m = check_clip_quality(clip.replace(root_pos=root))
    assert "scene_penetration_max" in m["failures"]


def test_hands_off_a_moving_object_fail(clips):
    clip = clips["largetable"]
    pos = clip.object_pos.copy()
    pos[0, :, 0] += 1.0  # the table moves 1 m away from the hands
    m = check_clip_quality(clip.replace(object_pos=pos))
    assert "hand_object_dist_max" in m["failures"] and m["hand_object_dist_max"] > 0.5


def test_foot_slip_hand_computation():
    t_len = 20
    foot = np.zeros((t_len, 3))
    foot[:, 2] = FOOT_Z
    foot[5:10, 0] = 0.01 * np.arange(5)  # drifts 4 cm while on the floor (frames 0-9)
    foot[10:14, 2] = FOOT_Z + 0.05  # lifted: travelling in the air is not slip
    foot[10:, 0] = 0.5
    slip, contact = foot_slip(foot)
    assert slip == pytest.approx(0.04)
    assert contact.sum() == 16 and not contact[10:14].any()


def test_balance_hand_computation():
    """COM over a 0.2 m square support (both feet still) counts as balanced; 5 cm outside does not."""
    t_len = 10
    square = np.array([[-0.1, -0.1], [-0.1, 0.1], [0.1, -0.1], [0.1, 0.1]])
    sole = np.broadcast_to(square, (t_len, 2, 4, 2)).copy()
    feet = np.zeros((t_len, 2, 3))
    contact = np.ones((t_len, 2), bool)
    com = np.zeros((t_len, 3))
    com[5:, 0] = 0.15  # outside by 5 cm (> 2 cm margin) for the last five frames
    r = _balance(com, sole, contact, feet, 50.0)
    assert r["balance_double_support_frac"] == pytest.approx(0.5)
    com[5:, 0] = 0.11  # within the margin
    assert _balance(com, sole, contact, feet, 50.0)["balance_static_frac"] == pytest.approx(1.0)


def test_object_sunk_into_floor_fails(clips):
    clip = clips["plasticbox"]
    pos = clip.object_pos.copy()
    pos[0, :, 2] -= 0.05  # the resting box sinks 5 cm into the floor
    m = check_clip_quality(clip.replace(object_pos=pos))
    assert "object_penetration_max" in m["failures"]
    assert m["object_penetration_max"] == pytest.approx(0.05, abs=1e-3)


def test_legs_inside_the_object_fail(clips):
    """The box moved 0.15 m towards the robot at the grasp puts knees/thighs inside it; the hands alone may press."""
    clip = clips["box_transport"]
    m = check_clip_quality(clip)
    assert m["body_object_penetration_max"] <= LIMITS["body_object_penetration_max"]
    assert m["robot_object_penetration_max"] > 0.01  # the palms do press into the box
    back = clip.root_pos[:, :2] - clip.object_pos[0, :, :2]
    back = 0.15 * back / np.linalg.norm(back, axis=-1, keepdims=True)
    pushed = clip.object_pos.copy()
    pushed[0, :, :2] += back
    bad = check_clip_quality(clip.replace(object_pos=pushed))
    assert "body_object_penetration_max" in bad["failures"], bad
