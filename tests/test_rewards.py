"""Stage-I reward, observation and termination terms against hand computations.

The reward and termination terms are the registered ones, bound from the env config's default entries
(``TrackingEnvConfig().rewards`` / ``.terminations``) exactly as ``chip.envs.core.Env`` binds them, and evaluated
on a stub env holding explicit tensors (the ``TrackingCommand`` properties, the core's action buffers, the
simulator's joint positions and contact forces).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from chip.envs import terms as registry
from chip.envs.tracking import observations as obs
from chip.envs.tracking import rewards as R
from chip.envs.tracking.config import TrackingEnvConfig
from chip.utils.rotations import quat_angle, quat_apply, quat_from_yaw, quat_mul

DT = 0.02
B, M, J, L, C = 14, 2, 29, 30, 2  # C contact categories of sim.contact_forces (N, L, C)
REWARD_TERMS = registry.bind_rewards(TrackingEnvConfig().rewards)
TERMINATION_TERMS = registry.bind_terminations(TrackingEnvConfig().terminations)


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


def stub_env(
    robot: dict,
    ref: dict,
    *,
    mask=None,
    present=None,
    action=None,
    last_action=None,
    joint_pos=None,
    force=None,
    undesired=None,
    failed=None,
) -> SimpleNamespace:
    """What the registered terms read: ``env.command`` (``TrackingCommand``), the core's buffers, ``env.sim``."""
    n = robot["body_pos"].shape[0]
    zeros_j = torch.zeros(n, J, dtype=torch.float64)
    raw = R.tracking_errors(
        robot["body_pos"],
        robot["body_quat"],
        robot["body_lin_vel"],
        robot["body_ang_vel"],
        ref["body_pos"],
        ref["body_quat"],
        ref["body_lin_vel"],
        ref["body_ang_vel"],
        robot["obj_pos"],
        robot["obj_quat"],
        ref["obj_pos"],
        ref["obj_quat"],
    )
    mask = torch.ones(n, M, dtype=torch.bool) if mask is None else mask
    command = SimpleNamespace(
        raw_errors=raw,
        errors=raw.nan_to_num(),
        object_active=mask,
        object_present=mask if present is None else present,
        anchor_z=robot["body_pos"][:, 0, 2],
        ref_anchor_z=ref["body_pos"][:, 0, 2],
    )
    sim = SimpleNamespace(
        joint_pos=zeros_j if joint_pos is None else joint_pos,
        contact_forces=torch.zeros(n, L, C, dtype=torch.float64) if force is None else force,
    )
    return SimpleNamespace(
        command=command,
        sim=sim,
        actions=zeros_j if action is None else action,
        last_actions=zeros_j if last_action is None else last_action,
        joint_low=-torch.ones(J, dtype=torch.float64),
        joint_high=torch.ones(J, dtype=torch.float64),
        undesired_contact_bodies=torch.ones(L, dtype=torch.bool) if undesired is None else undesired,
        failed=torch.zeros(n, dtype=torch.bool) if failed is None else failed,
    )


def terms_for(robot: dict, ref: dict, **kw) -> tuple[dict, torch.Tensor, object]:
    """The registered reward terms {name: (N,)}, r^E = Σ Δt w term (N,) and the raw errors."""
    env = stub_env(robot, ref, **kw)
    values = [t(env) for t in REWARD_TERMS]
    total, _ = registry.weighted_sum(REWARD_TERMS, values, DT, torch.zeros(len(values[0])))
    return {t.name: v for t, v in zip(REWARD_TERMS, values)}, total, env.command.raw_errors


def clone(state: dict) -> dict:
    return {k: v.clone() for k, v in state.items()}


def test_rbf_known_values():
    e = torch.tensor([0.0, 0.3, 0.6])
    np.testing.assert_allclose(R.rbf(e, 0.3).numpy(), [1.0, math.exp(-1.0), math.exp(-4.0)], rtol=1e-6)


def test_env_config_binds_the_paper_table_in_order():
    assert [t.name for t in REWARD_TERMS] == list(R.TERM_NAMES)
    assert {t.name: t.weight for t in REWARD_TERMS} == {
        "anchor_pos": 0.5,
        "anchor_rot": 0.5,
        "body_pos": 1.0,
        "body_rot": 1.0,
        "body_lin_vel": 1.0,
        "body_ang_vel": 1.0,
        "object_pos": 0.5,
        "object_rot": 0.5,
        "action_rate": -0.1,
        "joint_limit": -10.0,
        "undesired_contacts": -0.1,
    }
    assert [t.name for t in TERMINATION_TERMS] == ["anchor_height", "body_position", "object_position", "bad_world"]


def test_each_entry_holds_the_function_of_its_name():
    """The Stage-I entries are named as their term functions (no table between name and function)."""
    for bound in (REWARD_TERMS, TERMINATION_TERMS):
        assert all(t.func.__name__ == t.name for t in bound)
    with pytest.raises(ValueError, match="rewards.nope.func='chip.envs.tracking.terms:nope' does not resolve"):
        registry.bind_rewards({"nope": registry.TermConfig("chip.envs.tracking.terms:nope")})


def test_perfect_tracking_gives_unit_kernels_and_full_reward():
    ref = random_state()
    terms, total, _ = terms_for(clone(ref), ref)
    for k in ("anchor_pos", "anchor_rot", "body_pos", "body_rot", "body_lin_vel", "body_ang_vel"):
        np.testing.assert_allclose(terms[k].numpy(), 1.0, atol=1e-9, err_msg=k)
    for k in ("object_pos", "object_rot"):  # masked mean Σ m K / (Σ m + 1e-6) with both slots active
        np.testing.assert_allclose(terms[k].numpy(), M / (M + 1e-6), atol=1e-12, err_msg=k)
    for k in ("action_rate", "joint_limit", "undesired_contacts"):
        np.testing.assert_allclose(terms[k].numpy(), 0.0, atol=1e-12, err_msg=k)
    # Δt (0.5 + 0.5 + 1 + 1 + 1 + 1 + 0.5 + 0.5) = 0.02 · 6
    np.testing.assert_allclose(total.numpy(), 0.12, atol=1e-7)


def test_vertical_offset_of_whole_body_hits_anchor_and_every_body():
    ref, e = random_state(), 0.2
    robot = clone(ref)
    robot["body_pos"][..., 2] += e
    robot["obj_pos"][..., 2] += e  # object moves with the body: relative error 0
    terms, _, _ = terms_for(robot, ref)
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
    terms, _, err = terms_for(robot, ref)
    np.testing.assert_allclose(err.anchor_pos.numpy(), 0.4472135955, rtol=1e-9)  # |(0.4, -0.2)|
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
    terms, _, err = terms_for(robot, ref)
    np.testing.assert_allclose(err.body_rot[:, 7].numpy(), theta, rtol=1e-9)
    for name, e, s in (
        ("body_pos", e_p, 0.3),
        ("body_rot", theta, 0.4),
        ("body_lin_vel", e_v, 1.0),
        ("body_ang_vel", e_w, 3.14),
    ):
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
    terms, _, _ = terms_for(robot, ref, mask=mask)
    kp, kr = math.exp(-((e / 0.3) ** 2)), math.exp(-((theta / 0.4) ** 2))
    far = math.exp(-((10.0 / 0.3) ** 2))
    np.testing.assert_allclose(terms["object_pos"].numpy(), [kp / (1 + 1e-6), 0.0, (kp + far) / (2 + 1e-6)], rtol=1e-9)
    np.testing.assert_allclose(terms["object_rot"].numpy(), [kr / (1 + 1e-6), 0.0, (kr + 1.0) / (2 + 1e-6)], rtol=1e-9)


def test_penalties_hand_computed():
    ref = random_state(n=1)
    action = torch.zeros(1, J, dtype=torch.float64)
    action[0, :3] = torch.tensor([0.5, -1.0, 2.0])
    last = torch.zeros(1, J, dtype=torch.float64)
    last[0, 2] = 1.0
    q = torch.zeros(1, J, dtype=torch.float64)
    q[0, 0], q[0, 1], q[0, 2] = 1.3, -1.2, 5.0  # limits ±1 → violations 0.3, 0.2, min(4, 1)
    force = torch.zeros(1, L, C, dtype=torch.float64)  # per body and contact category [N]
    undesired = torch.ones(L, dtype=torch.bool)
    undesired[[6, 12]] = False  # e.g. ankles allowed
    force[0, 3, 0] = 5.0  # undesired, counted
    force[0, 4, 1] = 0.9  # below threshold
    force[0, 6, 0] = 50.0  # allowed body
    force[0, 8, 0], force[0, 8, 1] = 0.6, 0.6  # categories add up: 1.2 N > 1 N, counted once
    terms, total, _ = terms_for(
        clone(ref), ref, action=action, last_action=last, joint_pos=q, force=force, undesired=undesired
    )
    np.testing.assert_allclose(terms["action_rate"].numpy(), [0.25 + 1.0 + 1.0])
    np.testing.assert_allclose(terms["joint_limit"].numpy(), [0.3 + 0.2 + 1.0], rtol=1e-9)
    np.testing.assert_allclose(terms["undesired_contacts"].numpy(), [2.0])
    expected = DT * (6.0 - 0.1 * 2.25 - 10.0 * 1.5 - 0.1 * 2.0)
    np.testing.assert_allclose(total.numpy(), [expected], rtol=1e-6)  # 1e-6: the masked-mean epsilon


def test_undesired_contact_penalty_takes_the_max_over_a_force_history():
    force = torch.zeros(1, 2, L)  # (N, H, L) force norms over H = 2 substeps
    force[0, 0, 3], force[0, 1, 4], force[0, 0, 8], force[0, 1, 8] = 5.0, 0.9, 1.5, 2.0
    assert R.undesired_contact_penalty(force, torch.ones(L, dtype=torch.bool)).tolist() == [2.0]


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
    np.testing.assert_allclose(quat_angle(quat[0, 1], quat_from_yaw(torch.tensor(yaw + 0.2))).item(), 0.0, atol=1e-6)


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
    o2 = obs.reference_obs(
        rot(anchor_p) + t,
        quat_mul(qz.expand(n, 4), anchor_q),
        rot(p) + t,
        quat_mul(qz.expand(n, B, 4), ref_q),
        rot(v),
        rot(w),
        jp,
        default,
    )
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
    np.testing.assert_allclose(o[0, 9 : 9 + J].numpy(), 0.25)


def test_object_obs_zero_when_absent():
    n, k = 2, 1
    qa = torch.tensor([[1.0, 0, 0, 0]] * n)
    objq = torch.tensor([[[1.0, 0, 0, 0]]] * n)
    f = obs.object_obs(
        torch.zeros(n, 3),
        qa,
        torch.ones(n, k, 3),
        objq,
        torch.ones(n, k, 3),
        torch.ones(n, k, 3),
        objq,
        torch.tensor([[True], [True]]),
        torch.tensor([[True], [False]]),
    )
    assert f.shape == (n, 22 * k)
    assert torch.all(f[1] == 0) and f[0, -1] == 1.0 and torch.allclose(f[0, :3], torch.ones(3))


def termination_env(
    n: int, *, anchor_dz=None, body_err=None, obj_err=None, active=None, present=None, failed=None
) -> SimpleNamespace:
    """A stub env whose command carries the given errors (every other error 0)."""
    z = lambda *s: torch.zeros(n, *s)  # noqa: E731
    err = R.TrackingErrors(
        anchor_pos=z(),
        anchor_rot=z(),
        body_pos=z(B) if body_err is None else body_err,
        body_rot=z(B),
        body_lin_vel=z(B),
        body_ang_vel=z(B),
        object_pos=z(1) if obj_err is None else obj_err,
        object_rot=z(1),
        aligned_ref_pos=z(B, 3),
    )
    ones = torch.ones(n, err.object_pos.shape[-1], dtype=torch.bool)
    command = SimpleNamespace(
        errors=err,
        raw_errors=err,
        anchor_z=0.75 - (z() if anchor_dz is None else anchor_dz),
        ref_anchor_z=torch.full((n,), 0.75),
        object_active=ones if active is None else active,
        object_present=ones if present is None else present,
    )
    return SimpleNamespace(command=command, failed=torch.zeros(n, dtype=torch.bool) if failed is None else failed)


def reasons_of(env, cfg=None) -> dict[str, list[bool]]:
    bound = TERMINATION_TERMS if cfg is None else registry.bind_terminations(cfg)
    return {t.name: t(env).bool().tolist() for t in bound}


def test_early_termination_fires_on_failure_only():
    body_err = torch.full((5, B), 0.05)
    body_err[2, 10] = 0.6  # env 2: a hand far off its reference
    obj_err = torch.tensor([[0.1], [0.1], [0.1], [0.9], [0.1]])  # env 3 lost its object
    env = termination_env(
        5,
        anchor_dz=torch.tensor([0.01, 0.35, 0.0, 0.0, 0.0]),
        body_err=body_err,
        obj_err=obj_err,
        failed=torch.tensor([False, False, False, False, True]),
    )
    reasons = reasons_of(env)
    assert reasons == {
        "anchor_height": [False, True, False, False, False],  # env 1 fell 0.35 m > 0.25 m
        "body_position": [False, False, True, False, False],  # 0.6 m > 0.5 m
        "object_position": [False, False, False, True, False],  # 0.9 m > 0.5 m
        "bad_world": [False, False, False, False, True],
    }


def test_object_termination_checks_present_objects_by_default_and_active_ones_on_request():
    """Before the pick-up (m_o = 0) an object the clip has still ends the episode when 0.9 m off (the default)."""
    obj_err = torch.tensor([[0.9], [0.9], [0.9]])
    env = termination_env(
        3,
        obj_err=obj_err,
        active=torch.tensor([[True], [False], [False]]),
        present=torch.tensor([[True], [True], [False]]),
    )
    assert reasons_of(env)["object_position"] == [True, True, False]
    cfg = TrackingEnvConfig().terminations
    cfg["object_position"].params = {"threshold": 0.5, "when": "active"}
    assert reasons_of(env, cfg)["object_position"] == [True, False, False]


def test_threshold_zero_disables_a_termination():
    env = termination_env(2, anchor_dz=torch.tensor([1.0, 0.0]), body_err=torch.full((2, B), 2.0))
    cfg = TrackingEnvConfig().terminations
    assert reasons_of(env, cfg)["anchor_height"] == [True, False]
    for name in ("anchor_height", "body_position"):
        cfg[name].params = {"threshold": 0.0}
    r = reasons_of(env, cfg)
    assert r["anchor_height"] == [False, False] and r["body_position"] == [False, False]
