"""FK against C MuJoCo (mj_kinematics / mj_forward) and finite-difference velocities against mj_objectVelocity."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from chip.motion.kinematics import (
    angular_velocity,
    clip_kinematics,
    fk_batched,
    fk_mujoco,
    fk_torch,
    linear_velocity,
    neighbour_frames,
)
from chip.robot import g1
from chip.utils.rotations_np import quat_apply, quat_conj, quat_from_axis_angle, quat_mul


def _random_qpos(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    qpos = np.zeros((n, 36))
    qpos[:, :3] = rng.normal(size=(n, 3))
    qpos[:, 3:7] = rng.normal(size=(n, 4))  # not normalised: MuJoCo normalises, so must we
    qpos[:, 7:] = rng.uniform(-1.5, 1.5, size=(n, 29))
    return qpos


def _mj_forward_bodies(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    model = g1.load_model()
    data = mujoco.MjData(model)
    pos, quat = [], []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        pos.append(data.xpos[1:].copy())
        quat.append(data.xquat[1:].copy())
    return np.array(pos), np.array(quat)


def test_fk_batched_matches_c_mujoco():
    qpos = _random_qpos(200)
    ref_pos, ref_quat = _mj_forward_bodies(qpos)
    pos, quat = fk_batched(qpos)
    assert pos.shape == (200, 30, 3) and quat.shape == (200, 30, 4)
    np.testing.assert_allclose(pos, ref_pos, atol=1e-10)
    np.testing.assert_allclose(np.abs(np.sum(quat * ref_quat, axis=-1)), 1.0, atol=1e-10)
    mj_pos, _ = fk_mujoco(qpos)
    np.testing.assert_allclose(mj_pos, ref_pos, atol=1e-12)


def test_fk_torch_float32_and_chunking(monkeypatch):
    import chip.motion.kinematics as kin

    qpos = _random_qpos(50, seed=1)
    ref_pos, _ = fk_mujoco(qpos)
    monkeypatch.setattr(kin, "FK_CHUNK", 16)  # 4 chunks
    pos, quat = fk_torch(torch.from_numpy(qpos).float())
    assert pos.dtype == torch.float32
    np.testing.assert_allclose(pos.numpy(), ref_pos, atol=2e-5)


def test_fk_rejects_bad_shape():
    with pytest.raises(ValueError, match="qpos"):
        fk_batched(np.zeros((3, 35)))


def test_neighbour_frames_respect_clip_boundaries():
    prev, nxt = neighbour_frames(np.array([3, 1, 2]))
    np.testing.assert_array_equal(prev, [0, 0, 1, 3, 4, 4])
    np.testing.assert_array_equal(nxt, [1, 2, 2, 3, 5, 5])
    x = np.arange(6.0)[:, None] ** 2
    v = linear_velocity(x, prev, nxt, 0.5)
    np.testing.assert_allclose(v[:, 0], [2.0, 4.0, 6.0, 0.0, 18.0, 18.0])  # one-sided at ends, 0 for 1 frame


def test_angular_velocity_of_uniform_rotation_is_exact():
    w = np.array([0.3, -1.2, 2.0])  # rad/s, world frame
    t = np.arange(40) / 50.0
    q0 = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.7)
    q = quat_mul(quat_from_axis_angle(w / np.linalg.norm(w), np.linalg.norm(w) * t), q0)  # world-frame spin
    prev, nxt = neighbour_frames(np.array([40]))
    np.testing.assert_allclose(angular_velocity(q, prev, nxt, 1 / 50), np.tile(w, (40, 1)), atol=1e-10)
    np.testing.assert_allclose(angular_velocity(-q, prev, nxt, 1 / 50), np.tile(w, (40, 1)), atol=1e-10)


def _trajectory(t: np.ndarray):
    """Smooth root + joint trajectory and its analytic qvel (MuJoCo convention: free ang vel in body frame)."""
    w = np.array([0.2, -0.3, 0.8])
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    root_quat = quat_mul(quat_from_axis_angle(w / np.linalg.norm(w), np.linalg.norm(w) * t), q0)
    root_pos = np.stack([0.6 * t, 0.1 * np.sin(t), 0.75 + 0.02 * np.cos(3 * t)], axis=1)
    root_vel = np.stack([0.6 + 0 * t, 0.1 * np.cos(t), -0.06 * np.sin(3 * t)], axis=1)
    phase = np.arange(29) * 0.4
    joint_pos = g1.DEFAULT_JOINT_POS + 0.3 * np.sin(2.0 * t[:, None] + phase)
    joint_vel = 0.6 * np.cos(2.0 * t[:, None] + phase)
    local_w = quat_apply(quat_conj(root_quat), np.tile(w, (len(t), 1)))
    qvel = np.concatenate([root_vel, local_w, joint_vel], axis=1)  # (T, 35)
    return root_pos, root_quat, joint_pos, qvel, w


def test_finite_difference_velocities_match_mujoco_object_velocity():
    fps = 100.0
    t = np.arange(41) / fps
    root_pos, root_quat, joint_pos, qvel, w = _trajectory(t)
    kin = clip_kinematics(root_pos, root_quat, joint_pos, fps)
    model = g1.load_model()
    data = mujoco.MjData(model)
    res = np.zeros(6)
    lin_err = ang_err = 0.0
    for i in range(1, len(t) - 1):  # interior frames: central differences, O(h^2)
        data.qpos[:] = np.concatenate([root_pos[i], root_quat[i], joint_pos[i]])
        data.qvel[:] = qvel[i]
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(kin.body_pos[i], data.xpos[1:], atol=1e-10)
        for b in range(1, model.nbody):
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, b, res, 0)  # body frame, world axes
            ang_err = max(ang_err, np.abs(kin.body_ang_vel[i, b - 1] - res[:3]).max())
            lin_err = max(lin_err, np.abs(kin.body_lin_vel[i, b - 1] - res[3:]).max())
    # central-difference truncation error h^2/6 |x'''| at 100 fps: joints 0.3 sin(2t) over ~1 m lever arms
    assert lin_err < 5e-4 and ang_err < 5e-4  # measured ~1e-4
    np.testing.assert_allclose(kin.root_ang_vel, np.tile(w, (len(t), 1)), atol=1e-9)
    np.testing.assert_allclose(kin.joint_vel[1:-1], qvel[1:-1, 6:], atol=1e-3)
    np.testing.assert_allclose(kin.root_lin_vel[1:-1], qvel[1:-1, :3], atol=1e-3)
