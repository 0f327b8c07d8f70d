"""Stage-I reward, observation and termination terms against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from chip.envs.tracking import observations as obs
from chip.envs.tracking import rewards as R
from chip.envs.tracking.terminations import TerminationConfig, early_terminations, time_outs
from chip.utils.rotations import quat_angle, quat_apply, quat_from_yaw, quat_mul

CFG = R.RewardConfig()
DT = 0.02
B, M, J, L = 14, 2, 29, 30


def axis_angle_quat(axis, angle: float) -> torch.Tensor:
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return torch.tensor([math.cos(angle / 2), *(math.sin(angle / 2) * axis)], dtype=torch.float64)


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def random_state(n: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, B, 4, generator=g, dtype=torch.float64)
    oq = torch.randn(n, M, 4, generator=g, dtype=torch.float64)
    return {
        "body_pos": torch.randn(n, B, 3, generator=g, dtype=torch.float64),
        "body_quat": q / q.norm(dim=-1, keepdim=True),
        "body_lin_vel": torch.randn(n, B, 3, generator=g, dtype=torch.float64),
        "body_ang_vel": torch.randn(n, B, 3, generator=g, dtype=torch.float64),
        "obj_pos": torch.randn(n, M, 3, generator=g, dtype=torch.float64),
        "obj_quat": oq / oq.norm(dim=-1, keepdim=True),
    }


def terms_for(robot: dict, ref: dict, *, mask=None, action=None, last_action=None, joint_pos=None,
              force=None, undesired=None) -> tuple[dict, dict]:
    n = robot["body_pos"].shape[0]
    zeros_j = torch.zeros(n, J, dtype=torch.float64)
    return R.tracking_terms(
        cfg=CFG,
        body_pos=robot["body_pos"], body_quat=robot["body_quat"],
        body_lin_vel=robot["body_lin_vel"], body_ang_vel=robot["body_ang_vel"],
        ref_body_pos=ref["body_pos"], ref_body_quat=ref["body_quat"],
        ref_body_lin_vel=ref["body_lin_vel"], ref_body_ang_vel=ref["body_ang_vel"],
        obj_pos=robot["obj_pos"], obj_quat=robot["obj_quat"],
        ref_obj_pos=ref["obj_pos"], ref_obj_quat=ref["obj_quat"],
        obj_mask=torch.ones(n, M, dtype=torch.bool) if mask is None else mask,
        action=zeros_j if action is None else action,
        last_action=zeros_j if last_action is None else last_action,
        joint_pos=zeros_j if joint_pos is None else joint_pos,
        joint_low=-torch.ones(J, dtype=torch.float64), joint_high=torch.ones(J, dtype=torch.float64),
        contact_force=torch.zeros(n, L, dtype=torch.float64) if force is None else force,
        undesired=torch.ones(L, dtype=torch.bool) if undesired is None else undesired,
    )  # fmt: skip


def clone(state: dict) -> dict:
    return {k: v.clone() for k, v in state.items()}


def test_rbf_known_values():
    e = torch.tensor([0.0, 0.3, 0.6])
    np.testing.assert_allclose(R.rbf(e, 0.3).numpy(), [1.0, math.exp(-1.0), math.exp(-4.0)], rtol=1e-6)


def test_perfect_tracking_gives_unit_kernels_and_full_reward():
    ref = random_state()
    terms, err = terms_for(clone(ref), ref)
    for k in ("anchor_pos", "anchor_rot", "body_pos", "body_rot", "body_lin_vel", "body_ang_vel"):
        np.testing.assert_allclose(terms[k].numpy(), 1.0, atol=1e-9, err_msg=k)
    for k in ("object_pos", "object_rot"):  # masked mean Σ m K / (Σ m + 1e-6) with both slots active
        np.testing.assert_allclose(terms[k].numpy(), M / (M + 1e-6), atol=1e-12, err_msg=k)
    for k in ("action_rate", "joint_limit", "undesired_contacts"):
        np.testing.assert_allclose(terms[k].numpy(), 0.0, atol=1e-12, err_msg=k)
    total, contrib = R.weighted_reward(terms, CFG.weights(), DT)
    # Δt (0.5 + 0.5 + 1 + 1 + 1 + 1 + 0.5 + 0.5) = 0.02 · 6
    np.testing.assert_allclose(total.numpy(), 0.12, atol=1e-7)
    assert set(contrib) == set(R.TERM_NAMES)


def test_vertical_offset_of_whole_body_hits_anchor_and_every_body():
    ref, e = random_state(), 0.2
    robot = clone(ref)
    robot["body_pos"][..., 2] += e
    robot["obj_pos"][..., 2] += e  # object moves with the body: relative error 0
    terms, _ = terms_for(robot, ref)
    k = math.exp(-((e / 0.3) ** 2))
    np.testing.assert_allclose(terms["anchor_pos"].numpy(), k, rtol=1e-9)
    # the alignment keeps the reference pelvis height, so every body is off by e
    np.testing.assert_allclose(terms["body_pos"].numpy(), k, rtol=1e-9)
    np.testing.assert_allclose(terms["object_pos"].numpy(), M / (M + 1e-6), atol=1e-12)


def test_planar_shift_and_yaw_of_whole_body_only_hit_anchor_terms():
    ref = random_state()
    robot = clone(ref)
    yaw, shift = 0.3, torch.tensor([0.4, -0.2, 0.0], dtype=torch.float64)
    qz = quat_from_yaw(torch.tensor(yaw, dtype=torch.float64)).expand(3, B, 4)
    pivot = ref["body_pos"][:, :1]
    robot["body_pos"] = pivot + quat_apply(qz, ref["body_pos"] - pivot) + shift
    robot["body_quat"] = quat_mul(qz, ref["body_quat"])
    robot["body_lin_vel"] = ref["body_lin_vel"]  # velocities are global and not aligned: keep them equal
    terms, err = terms_for(robot, ref)
    np.testing.assert_allclose(err["anchor_pos"].numpy(), 0.4472135955, rtol=1e-9)  # |(0.4, -0.2)|
    np.testing.assert_allclose(terms["anchor_pos"].numpy(), math.exp(-(0.2 / 0.09)), rtol=1e-9)
    np.testing.assert_allclose(terms["anchor_rot"].numpy(), math.exp(-((yaw / 0.4) ** 2)), rtol=1e-9)
    np.testing.assert_allclose(terms["body_pos"].numpy(), 1.0, atol=1e-9)
    np.testing.assert_allclose(terms["body_rot"].numpy(), 1.0, atol=1e-9)


def test_single_body_offsets_give_known_mean_kernels():
    ref = random_state()
    robot = clone(ref)
    e_p, theta, e_v, e_w = 0.15, 0.5, 0.7, 2.0
    robot["body_pos"][:, 5] += torch.tensor([0.0, e_p, 0.0], dtype=torch.float64)
    robot["body_quat"][:, 7] = quat_mul(ref["body_quat"][:, 7], axis_angle_quat([1, 2, 3], theta).expand(3, 4))
    robot["body_lin_vel"][:, 3] += torch.tensor([e_v, 0.0, 0.0], dtype=torch.float64)
    robot["body_ang_vel"][:, 9] += torch.tensor([0.0, 0.0, -e_w], dtype=torch.float64)
    terms, err = terms_for(robot, ref)
    np.testing.assert_allclose(err["body_rot"][:, 7].numpy(), theta, rtol=1e-9)
    for name, e, s in (("body_pos", e_p, 0.3), ("body_rot", theta, 0.4), ("body_lin_vel", e_v, 1.0),
                       ("body_ang_vel", e_w, 3.14)):  # fmt: skip
        np.testing.assert_allclose(terms[name].numpy(), (13 + math.exp(-((e / s) ** 2))) / 14, rtol=1e-9)
    np.testing.assert_allclose(terms["anchor_pos"].numpy(), 1.0)


def test_object_terms_masked_by_activity():
    ref = random_state()
    robot = clone(ref)
    e, theta = 0.25, 0.6
    robot["obj_pos"][:, 0, 0] += e
    robot["obj_quat"][:, 0] = quat_mul(axis_angle_quat([0, 0, 1], theta).expand(3, 4), ref["obj_quat"][:, 0])
    robot["obj_pos"][:, 1, 1] += 10.0  # slot 1 is inactive in env 0 and 1
    mask = torch.tensor([[True, False], [False, False], [True, True]])
    terms, _ = terms_for(robot, ref, mask=mask)
    kp, kr = math.exp(-((e / 0.3) ** 2)), math.exp(-((theta / 0.4) ** 2))
    far = math.exp(-((10.0 / 0.3) ** 2))
    np.testing.assert_allclose(terms["object_pos"].numpy(), [kp / (1 + 1e-6), 0.0, (kp + far) / (2 + 1e-6)],
                               rtol=1e-9)  # fmt: skip
    np.testing.assert_allclose(terms["object_rot"].numpy(), [kr / (1 + 1e-6), 0.0, (kr + 1.0) / (2 + 1e-6)],
                               rtol=1e-9)  # fmt: skip


def test_penalties_hand_computed():
    ref = random_state(n=1)
    action = torch.zeros(1, J, dtype=torch.float64)
    action[0, :3] = torch.tensor([0.5, -1.0, 2.0])
    last = torch.zeros(1, J, dtype=torch.float64)
    last[0, 2] = 1.0
    q = torch.zeros(1, J, dtype=torch.float64)
    q[0, 0], q[0, 1], q[0, 2] = 1.3, -1.2, 5.0  # limits ±1 → violations 0.3, 0.2, min(4, 1)
    force = torch.zeros(1, 2, L, dtype=torch.float64)  # history of 2 substeps
    undesired = torch.ones(L, dtype=torch.bool)
    undesired[[6, 12]] = False  # e.g. ankles allowed
    force[0, 0, 3] = 5.0  # undesired, counted
    force[0, 1, 4] = 0.9  # below threshold
    force[0, 1, 6] = 50.0  # allowed body
    force[0, 0, 8] = 1.5
    force[0, 1, 8] = 2.0  # same body twice counts once
    terms, _ = terms_for(clone(ref), ref, action=action, last_action=last, joint_pos=q, force=force,
                         undesired=undesired)  # fmt: skip
    np.testing.assert_allclose(terms["action_rate"].numpy(), [0.25 + 1.0 + 1.0])
    np.testing.assert_allclose(terms["joint_limit"].numpy(), [0.3 + 0.2 + 1.0], rtol=1e-9)
    np.testing.assert_allclose(terms["undesired_contacts"].numpy(), [2.0])
    total, _ = R.weighted_reward(terms, CFG.weights(), DT)
    expected = DT * (6.0 - 0.1 * 2.25 - 10.0 * 1.5 - 0.1 * 2.0)
    np.testing.assert_allclose(total.numpy(), [expected], rtol=1e-6)  # 1e-6: the masked-mean epsilon


def test_alignment_keeps_reference_height_and_matches_yaw():
    ref_pos = torch.tensor([[[1.0, 2.0, 0.8], [1.5, 2.0, 0.3]]], dtype=torch.float64)  # pelvis + one body
    ref_yaw, yaw = 0.7, -0.4
    ref_q = quat_from_yaw(torch.tensor([[ref_yaw, ref_yaw + 0.2]], dtype=torch.float64))
    robot_q = quat_from_yaw(torch.tensor([yaw], dtype=torch.float64))
    robot_p = torch.tensor([[5.0, -1.0, 0.6]], dtype=torch.float64)
    pos, quat = R.align_reference(robot_p, robot_q, ref_pos[:, 0], ref_q[:, 0], ref_pos, ref_q)
    np.testing.assert_allclose(pos[0, 0].numpy(), [5.0, -1.0, 0.8], atol=1e-12)  # ref pelvis height kept
    # the aligned reference pelvis has the robot's yaw; the body offset turns by yaw - ref_yaw
    np.testing.assert_allclose(quat_angle(quat[0, 0], robot_q[0]).item(), 0.0, atol=1e-7)
    expected = np.array([5.0, -1.0, 0.8]) + rot_z(yaw - ref_yaw) @ np.array([0.5, 0.0, -0.5])
    np.testing.assert_allclose(pos[0, 1].numpy(), expected, atol=1e-12)
    np.testing.assert_allclose(quat_angle(quat[0, 1], quat_from_yaw(torch.tensor(yaw + 0.2))).item(), 0.0,
                               atol=1e-6)  # fmt: skip


def test_alignment_with_tilt_matches_scipy_formula():
    from scipy.spatial.transform import Rotation

    g = torch.Generator().manual_seed(7)
    q = torch.randn(2, 4, generator=g, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    robot_q, ref_q = q[:1], q[1:]
    robot_p = torch.tensor([[0.3, 0.1, 0.5]], dtype=torch.float64)
    ref_pos = torch.tensor([[[1.0, 2.0, 0.8], [1.2, 1.7, 1.1]]], dtype=torch.float64)
    pos, _ = R.align_reference(robot_p, robot_q, ref_pos[:, 0], ref_q, ref_pos, ref_q.expand(1, 2, 4))
    to_scipy = lambda x: Rotation.from_quat(x.numpy()[[1, 2, 3, 0]])  # noqa: E731  (scipy is xyzw)
    rel = to_scipy(robot_q[0]) * to_scipy(ref_q[0]).inv()
    rel_yaw = rel.apply([1.0, 0.0, 0.0])  # heading of the x axis
    rz = rot_z(math.atan2(rel_yaw[1], rel_yaw[0]))
    expected = np.array([0.3, 0.1, 0.8]) + rz @ (ref_pos[0, 1] - ref_pos[0, 0]).numpy()
    np.testing.assert_allclose(pos[0, 1].numpy(), expected, atol=1e-12)


def test_quat_angle_matches_arccos_formula():
    g = torch.Generator().manual_seed(1)
    a, b = torch.randn(64, 4, generator=g, dtype=torch.float64), torch.randn(64, 4, generator=g, dtype=torch.float64)
    a, b = a / a.norm(dim=-1, keepdim=True), b / b.norm(dim=-1, keepdim=True)
    ref = 2 * np.arccos(np.clip(np.abs((a * b).sum(-1).numpy()), 0, 1))
    np.testing.assert_allclose(quat_angle(a, b).numpy(), ref, atol=1e-9)
    np.testing.assert_allclose(quat_angle(a, -a).numpy(), 0.0, atol=1e-9)  # double cover


def test_reference_obs_invariant_to_world_translation_and_yaw():
    g = torch.Generator().manual_seed(3)
    n = 4
    q = torch.randn(n, B, 4, generator=g, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    p, v, w = (torch.randn(n, B, 3, generator=g, dtype=torch.float64) for _ in range(3))
    anchor_p, anchor_q = torch.randn(n, 3, generator=g, dtype=torch.float64), q[:, 0]
    ref_q = torch.roll(q, 1, dims=1)
    jp = torch.randn(n, J, generator=g, dtype=torch.float64)
    default = torch.zeros(J, dtype=torch.float64)
    o1 = obs.reference_obs(anchor_p, anchor_q, p, ref_q, v, w, jp, default)
    qz = quat_from_yaw(torch.tensor(1.1, dtype=torch.float64))
    t = torch.tensor([3.0, -2.0, 0.5], dtype=torch.float64)
    rot = lambda x: quat_apply(qz.expand(x.shape[:-1] + (4,)), x)  # noqa: E731
    o2 = obs.reference_obs(rot(anchor_p) + t, quat_mul(qz.expand(n, 4), anchor_q), rot(p) + t,
                           quat_mul(qz.expand(n, B, 4), ref_q), rot(v), rot(w), jp, default)  # fmt: skip
    assert o1.shape == (n, 15 * B + J)
    np.testing.assert_allclose(o1.numpy(), o2.numpy(), atol=1e-9)


def test_proprio_obs_gravity_and_frames():
    q = axis_angle_quat([1, 0, 0], math.pi / 2)[None]  # rolled 90°: gravity along -y... in base frame
    v = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    jp = torch.full((1, J), 0.5, dtype=torch.float64)
    o = obs.proprio_obs(q, v, v, jp, jp, torch.full((J,), 0.25, dtype=torch.float64), jp)
    assert o.shape == (1, 9 + 3 * J)
    np.testing.assert_allclose(o[0, :3].numpy(), [0.0, -1.0, 0.0], atol=1e-12)  # R_x(90°)ᵀ (0, 0, -1)
    np.testing.assert_allclose(o[0, 3:6].numpy(), [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(o[0, 9:9 + J].numpy(), 0.25)


def test_object_obs_zero_when_absent():
    n, k = 2, 1
    qa = torch.tensor([[1.0, 0, 0, 0]] * n)
    objq = torch.tensor([[[1.0, 0, 0, 0]]] * n)
    f = obs.object_obs(torch.zeros(n, 3), qa, torch.ones(n, k, 3), objq, torch.ones(n, k, 3),
                       torch.ones(n, k, 3), objq, torch.tensor([[True], [True]]), torch.tensor([[True], [False]]))
    assert f.shape == (n, 22 * k)
    assert torch.all(f[1] == 0) and f[0, -1] == 1.0 and torch.allclose(f[0, :3], torch.ones(3))


def test_early_termination_fires_on_failure_only():
    cfg = TerminationConfig()
    ref_z = torch.tensor([0.75, 0.75, 0.75, 0.75, 0.75])
    z = torch.tensor([0.74, 0.40, 0.75, 0.75, 0.75])  # env 1 fell
    body_err = torch.full((5, B), 0.05)
    body_err[2, 10] = 0.6  # env 2: a hand far off its reference
    obj_err = torch.tensor([[0.1], [0.1], [0.1], [0.9], [0.9]])
    obj_mask = torch.tensor([[True], [True], [True], [True], [False]])  # env 3 lost an active object
    bad = torch.tensor([False, False, False, False, True])
    reasons = early_terminations(cfg, ref_z, z, body_err, obj_err, obj_mask, bad)
    assert reasons["anchor_height"].tolist() == [False, True, False, False, False]
    assert reasons["body_position"].tolist() == [False, False, True, False, False]
    assert reasons["object_position"].tolist() == [False, False, False, True, False]
    assert reasons["bad_world"].tolist() == [False, False, False, False, True]
    good = torch.stack(list(reasons.values())).any(0)
    assert not good[0]


@pytest.mark.parametrize("cap", [3, 10])
def test_time_outs(cap):
    fin = torch.tensor([False, True, False])
    steps = torch.tensor([3, 1, 9])
    assert time_outs(fin, steps, cap).tolist() == [cap == 3, True, cap <= 9]
