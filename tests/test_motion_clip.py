"""Clip format: save/load round trip, joint reordering by name, and every validation error."""

from __future__ import annotations

import numpy as np
import pytest

from chip.motion.clip import FORMAT_VERSION, MotionClip, MotionFormatError
from chip.robot.g1 import DEFAULT_JOINT_POS, JOINT_NAMES

T = 6


def _arrays(**over) -> dict:
    """A valid on-disk dict written directly with numpy (not via MotionClip.save)."""
    rng = np.random.default_rng(0)
    a = {
        "format_version": np.array(FORMAT_VERSION),
        "fps": np.array(50.0),
        "root_pos": rng.normal(size=(T, 3)) * 0.1 + [0.0, 0.0, 0.75],  # a plausible pelvis
        "root_quat": np.tile([1.0, 0.0, 0.0, 0.0], (T, 1)),
        "joint_pos": DEFAULT_JOINT_POS + rng.normal(size=(T, 29)) * 0.1,
        "joint_names": np.array(JOINT_NAMES),
        "object_names": np.array(["box_0"]),
        "object_assets": np.array(["box"]),
        "object_pos": rng.normal(size=(1, T, 3)) * 0.1 + [0.5, 0.0, 0.4],
        "object_quat": np.tile([0.0, 0.0, 0.0, 1.0], (1, T, 1)),
        "object_active": np.array([[False, True, True, True, True, False]]),
        "scene_id": np.array("room_007"),
        "text": np.array("carry a box"),
        "category": np.array("box_transport"),
        "source": np.array("test"),
        "license": np.array("CC0"),
        "name": np.array(""),
    }
    a.update(over)
    return {k: v for k, v in a.items() if v is not None}


def _write(tmp_path, **over):
    path = tmp_path / "clip.npz"
    np.savez(path, **_arrays(**over))
    return path


def test_load_independently_written_file(tmp_path):
    a = _arrays()
    clip = MotionClip.load(_write(tmp_path))
    assert clip.name == "clip"  # empty name -> file stem
    assert clip.num_frames == T and clip.num_objects == 1 and clip.fps == 50.0
    assert clip.duration == pytest.approx((T - 1) / 50)
    np.testing.assert_allclose(clip.joint_pos, a["joint_pos"])
    np.testing.assert_allclose(clip.object_pos, a["object_pos"])
    np.testing.assert_array_equal(clip.object_active, a["object_active"])
    assert (clip.scene_id, clip.text, clip.category, clip.license) == (
        "room_007",
        "carry a box",
        "box_transport",
        "CC0",
    )
    np.testing.assert_allclose(clip.qpos()[:, 7:], a["joint_pos"])


def test_save_load_round_trip(tmp_path):
    clip = MotionClip.load(_write(tmp_path))
    back = MotionClip.load(clip.save(tmp_path / "sub" / "again"))  # suffix added, dirs created
    assert back.name == "clip"
    for f in ("root_pos", "root_quat", "joint_pos", "object_pos", "object_quat"):
        np.testing.assert_allclose(getattr(back, f), getattr(clip, f), atol=1e-6)  # float32 storage
    np.testing.assert_array_equal(back.object_active, clip.object_active)
    assert back.object_names == ("box_0",) and back.object_assets == ("box",)


def test_no_objects_defaults(tmp_path):
    path = _write(
        tmp_path,
        object_names=None,
        object_assets=None,
        object_pos=None,
        object_quat=None,
        object_active=None,
        scene_id=None,
        text=None,
        category=np.array("locomotion"),
    )
    clip = MotionClip.load(path)
    assert clip.object_pos.shape == (0, T, 3) and clip.object_quat.shape == (0, T, 4)
    assert clip.object_active.shape == (0, T) and clip.scene_id == ""
    back = MotionClip.load(clip.save(tmp_path / "b.npz"))
    assert back.num_objects == 0


def test_permuted_joint_names_are_reordered(tmp_path):
    perm = np.random.default_rng(1).permutation(29)
    values = np.tile(np.arange(29.0) * 0.01, (T, 1))  # value j/100 in column of JOINT_NAMES[j] (within limits)
    path = _write(tmp_path, joint_names=np.array(JOINT_NAMES)[perm], joint_pos=values[:, perm])
    clip = MotionClip.load(path)
    assert clip.joint_names == JOINT_NAMES
    np.testing.assert_array_equal(clip.joint_pos, values)


def test_quaternions_renormalised_within_tolerance(tmp_path):
    clip = MotionClip.load(_write(tmp_path, root_quat=np.tile([1.0005, 0, 0, 0], (T, 1))))
    np.testing.assert_allclose(np.linalg.norm(clip.root_quat, axis=1), 1.0)


BAD = {
    "non-unit root quat": (dict(root_quat=np.tile([0.9, 0.1, 0, 0], (T, 1))), "root_quat", "unit"),
    "non-unit object quat": (dict(object_quat=np.zeros((1, T, 4))), "object_quat", "unit"),
    "fps zero": (dict(fps=np.array(0.0)), "fps", "within [2.5, 1000] Hz, got 0.0"),
    "fps negative": (dict(fps=np.array(-30.0)), "fps", "within [2.5, 1000] Hz"),
    "fps absurd": (dict(fps=np.array(1e6)), "fps", "within [2.5, 1000] Hz, got 1000000.0"),
    "fps nan": (dict(fps=np.array(np.nan)), "fps", "within [2.5, 1000] Hz"),
    # 6 frames at 500 Hz = 0.01 s < one 0.02 s control step; 3e5 frames at 2.5 Hz would be 33 h (not built here)
    "shorter than a control step": (dict(fps=np.array(500.0)), "fps", "6 frames at 500 Hz last 0.01 s"),
    "joint in degrees": (
        dict(joint_pos=np.rad2deg(DEFAULT_JOINT_POS) + np.zeros((T, 29))),
        "joint_pos",
        "left_knee_joint = 38.331 rad at frame 0 is outside the G1's range [-0.087, 2.880]",
    ),
    "root far away": (dict(root_pos=np.tile([2e3, 0.0, 0.75], (T, 1))), "root_pos", "|x|, |y| <= 1000 m"),
    "root under the floor": (dict(root_pos=np.tile([0.0, 0.0, -3.0], (T, 1))), "root_pos", "z in [-1, 5] m"),
    "root in the sky": (dict(root_pos=np.tile([0.0, 0.0, 50.0], (T, 1))), "root_pos", "[0.0, 0.0, 50.0] at index [0]"),
    "object far away": (dict(object_pos=np.full((1, T, 3), 1e4)), "object_pos", "not a plausible position"),
    "unknown object asset": (
        dict(object_assets=np.array(["dustbin"])),
        "object_assets",
        "unknown object asset(s) ['dustbin']; registered ids: ['box', 'largetable'",
    ),
    "object category without object": (
        dict(
            category=np.array("trashcan"),
            object_names=np.array([], dtype=str),
            object_assets=np.array([], dtype=str),
            object_pos=np.zeros((0, T, 3)),
            object_quat=np.zeros((0, T, 4)),
            object_active=np.zeros((0, T), bool),
        ),
        "object_assets",
        "a 'trashcan' clip must carry its object 'trashcan'; got []",
    ),
    "another category's object": (
        dict(category=np.array("trashcan")),
        "object_assets",
        "a 'trashcan' clip carries ['box'], the object of another category",
    ),
    "nan joint": (dict(joint_pos=np.full((T, 29), np.nan)), "joint_pos", "finite"),
    "inf root": (dict(root_pos=np.full((T, 3), np.inf)), "root_pos", "finite"),
    "wrong joint count": (dict(joint_pos=np.zeros((T, 23))), "joint_pos", "shape"),
    "wrong joint names": (dict(joint_names=np.array([f"j{i}" for i in range(29)])), "joint_names", "permutation"),
    "duplicate joint": (dict(joint_names=np.array(JOINT_NAMES[:28] + JOINT_NAMES[:1])), "joint_names", "missing"),
    "too few names": (dict(joint_names=np.array(JOINT_NAMES[:23])), "joint_names", "29"),
    "missing root_quat": (dict(root_quat=None), "root_quat", "missing"),
    "missing fps": (dict(fps=None), "fps", "missing"),
    "missing joint_names": (dict(joint_names=None), "joint_names", "missing"),
    "missing category": (dict(category=None), "category", "missing"),
    "bad category": (dict(category=np.array("dance")), "category", "locomotion"),
    "frame mismatch": (dict(root_quat=np.tile([1.0, 0, 0, 0], (T + 1, 1))), "root_quat", "shape"),
    "object frames": (dict(object_pos=np.zeros((1, T - 1, 3))), "object_pos", "shape"),
    "asset count": (dict(object_assets=np.array(["box", "box"])), "object_assets", "1 names"),
    "active shape": (dict(object_active=np.ones((2, T), bool)), "object_active", "bool array"),
    "version": (dict(format_version=np.array(2)), "format_version", "expected 1"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_validation_errors_name_file_and_field(tmp_path, case):
    over, field, expected = BAD[case]
    path = _write(tmp_path, **over)
    with pytest.raises(MotionFormatError) as e:
        MotionClip.load(path)
    assert e.value.field == field
    assert str(path) in str(e.value) and expected in str(e.value)


def test_not_an_npz(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_text("not a zip")
    with pytest.raises(MotionFormatError, match="junk.npz"):
        MotionClip.load(path)


def test_limits_follow_the_mjcf_and_admit_the_tolerance(tmp_path):
    import mujoco

    from chip.motion.clip import JOINT_LIMIT_TOL, joint_limits
    from chip.robot.g1 import G1_XML

    model = mujoco.MjModel.from_xml_path(str(G1_XML))  # independent read of the ranges
    knee = model.jnt_range[model.joint("left_knee_joint").id]
    lo, hi = joint_limits()
    j = JOINT_NAMES.index("left_knee_joint")
    assert (lo[j], hi[j]) == pytest.approx((knee[0], knee[1])) and knee[1] == pytest.approx(2.8798)
    q = np.tile(DEFAULT_JOINT_POS, (T, 1))
    q[2, j] = knee[1] + JOINT_LIMIT_TOL - 0.01  # within the tolerance: accepted
    assert MotionClip.load(_write(tmp_path, joint_pos=q)).joint_pos[2, j] == pytest.approx(q[2, j], abs=1e-6)
    q[2, j] = knee[1] + JOINT_LIMIT_TOL + 0.01
    with pytest.raises(MotionFormatError, match="left_knee_joint = 3.190 rad at frame 2"):
        MotionClip.load(_write(tmp_path, joint_pos=q))
    # exactly one control step (2 frames at 50 Hz) is the shortest clip
    two = {
        k: v[..., :2, :] if k in ("object_pos", "object_quat") else v[:2]
        for k, v in _arrays().items()
        if k in ("root_pos", "root_quat", "joint_pos", "object_pos", "object_quat")
    }
    two["object_active"] = np.ones((1, 2), bool)
    assert MotionClip.load(_write(tmp_path, **two)).duration == pytest.approx(0.02)
    # the longest: 1 h (9001 frames at 2.5 Hz); one frame more is refused (a wrong frame rate)
    n = 9001
    ok = dict(
        root_pos=np.tile([0.0, 0.0, 0.75], (n, 1)),
        root_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
        joint_pos=np.tile(DEFAULT_JOINT_POS, (n, 1)),
        category="locomotion",
    )
    assert MotionClip(fps=2.5, **ok).duration == pytest.approx(3600.0)
    with pytest.raises(MotionFormatError, match="9002 frames at 2.5 Hz last 3600 s; expected between 0.02 s"):
        MotionClip(fps=2.5, **{k: np.concatenate([v, v[-1:]]) if k != "category" else v for k, v in ok.items()})


def test_construction_validates_too():
    with pytest.raises(MotionFormatError, match="fps"):
        MotionClip(
            fps=-1,
            root_pos=np.zeros((2, 3)),
            root_quat=np.tile([1.0, 0, 0, 0], (2, 1)),
            joint_pos=np.zeros((2, 29)),
            category="locomotion",
        )
