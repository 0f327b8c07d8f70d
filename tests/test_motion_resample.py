"""Resampling to 50 Hz: linear interpolation within its analytic error bound, slerp exact for uniform rotation."""

from __future__ import annotations

import numpy as np
import pytest

from chip.motion.clip import MotionClip
from chip.motion.resample import resample_clip, sample_points
from chip.robot.g1 import DEFAULT_JOINT_POS
from chip.utils.rotations_np import quat_from_axis_angle, quat_mul

AMP, OMEGA = 0.4, 2 * np.pi * 1.5  # joint sine amplitude (rad) and angular frequency (rad/s)
AXIS = np.array([1.0, 2.0, 2.0]) / 3.0
RATE = 1.7  # rad/s uniform root rotation


def _clip(fps: float, frames: int) -> MotionClip:
    t = np.arange(frames) / fps
    q0 = np.array([np.cos(0.3), 0.0, np.sin(0.3), 0.0])
    return MotionClip(
        fps=fps,
        root_pos=np.stack([t, 2 * t, 0.75 + 0 * t], axis=1),
        root_quat=quat_mul(quat_from_axis_angle(AXIS, RATE * t), q0),
        joint_pos=DEFAULT_JOINT_POS + AMP * np.sin(OMEGA * t[:, None] + np.arange(29)),
        object_names=("box_0",),
        object_assets=("box",),
        object_pos=np.stack([t, 0 * t, 0 * t], axis=1)[None],
        object_quat=quat_from_axis_angle(AXIS, -RATE * t)[None],
        object_active=(np.arange(frames) >= 10)[None],
        category="box_transport",
    )


def test_sample_points_cover_clip():
    i0, i1, alpha = sample_points(31, 30.0, 50.0)  # 1 s at 30 fps -> 51 frames at 50 Hz
    assert len(i0) == 51 and i0[-1] == 30 and alpha[-1] == pytest.approx(0.0)
    np.testing.assert_allclose(i0 + alpha, np.arange(51) * 0.6, atol=1e-12)
    assert len(sample_points(32, 30.0, 50.0)[0]) == 52  # 31/30 s -> floor(51.67) + 1


def test_sine_30_to_50_within_linear_interpolation_bound():
    src = _clip(30.0, 61)
    out = resample_clip(src, 50.0)
    assert out.fps == 50.0 and out.num_frames == 101
    t = np.arange(out.num_frames) / 50.0
    truth = DEFAULT_JOINT_POS + AMP * np.sin(OMEGA * t[:, None] + np.arange(29))
    err = np.abs(out.joint_pos - truth).max()
    bound = AMP * OMEGA**2 * (1 / 30) ** 2 / 8  # |f''| h^2 / 8 for piecewise-linear interpolation
    assert err <= bound
    assert err > 0.1 * bound  # it really interpolated (the sine is not recomputed)
    np.testing.assert_allclose(out.root_pos[:, :2], np.stack([t, 2 * t], axis=1), atol=1e-12)  # linear: exact
    np.testing.assert_allclose(out.joint_pos[::5], src.joint_pos[::3], atol=1e-12)  # shared instants


def test_slerp_exact_for_uniform_rotation():
    out = resample_clip(_clip(30.0, 61), 50.0)
    t = np.arange(out.num_frames) / 50.0
    q0 = np.array([np.cos(0.3), 0.0, np.sin(0.3), 0.0])
    truth = quat_mul(quat_from_axis_angle(AXIS, RATE * t), q0)
    np.testing.assert_allclose(np.abs(np.sum(out.root_quat * truth, axis=1)), 1.0, atol=1e-12)
    obj_truth = quat_from_axis_angle(AXIS, -RATE * t)
    np.testing.assert_allclose(np.abs(np.sum(out.object_quat[0] * obj_truth, axis=1)), 1.0, atol=1e-12)
    assert np.all(np.sum(out.root_quat[1:] * out.root_quat[:-1], axis=1) > 0)  # sign-continuous


def test_active_mask_nearest_frame():
    out = resample_clip(_clip(30.0, 61), 50.0)
    src_time_on = 10 / 30
    t = np.arange(out.num_frames) / 50.0
    # nearest source frame to t is >= 10  <=>  t >= (9.5) / 30
    np.testing.assert_array_equal(out.object_active[0], t * 30 >= 9.5 - 1e-9)
    assert out.object_active[0, int(np.ceil(src_time_on * 50))]


def test_50hz_keeps_frames():
    src = _clip(50.0, 20)
    assert resample_clip(src, 50.0) is src


def test_down_sampling_120_fps():
    out = resample_clip(_clip(120.0, 241), 50.0)
    t = np.arange(out.num_frames) / 50.0
    assert out.num_frames == 101
    truth = DEFAULT_JOINT_POS + AMP * np.sin(OMEGA * t[:, None] + np.arange(29))
    assert np.abs(out.joint_pos - truth).max() <= AMP * OMEGA**2 * (1 / 120) ** 2 / 8
