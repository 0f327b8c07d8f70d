"""TrackingEnv on the real sim (warp CPU): RSI, scenes/objects per world, terminations, time-outs, bad worlds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import OBS_GROUPS, TrackingEnv, object_slot_table
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import synthetic_clip

# clip 0 locomotion (no object), 1 box transport (box), 2 scene (room_000), 3 box transport walking
CLIPS = [
    synthetic_clip("locomotion", 2.0, speed=0.3, yaw=0.5, name="walk"),
    synthetic_clip("box_transport", 2.0, name="box_stand"),
    synthetic_clip("scene", 2.0, speed=0.2, yaw=-0.3, name="scene_walk", scene_id="room_000"),
    synthetic_clip("box_transport", 2.0, speed=0.3, yaw=1.0, name="box_walk"),
]


@pytest.fixture(scope="module")
def env():
    lib = MotionLibrary(CLIPS, "cpu", progress=False)
    return TrackingEnv(TrackingEnvConfig(), lib, num_envs=4, device="cpu", seed=0)


def start(env, clips, times):
    ids = torch.arange(env.num_envs)
    env.reset_to(ids, torch.tensor(clips), torch.tensor(times, dtype=torch.float32))


def test_object_slot_table():
    assets, src = object_slot_table([[], ["box"], ["trashcan", "box"]], 2)
    assert assets == ("box", "trashcan")
    assert src.tolist() == [[-1, -1], [0, -1], [1, 0]]


def test_rsi_puts_robot_and_objects_on_reference(env):
    clips, times = [0, 1, 2, 3], [0.3, 1.5, 0.7, 1.2]
    start(env, clips, times)
    f = env.lib.query(torch.tensor(clips), torch.tensor(times))
    sim = env.sim
    np.testing.assert_allclose(sim.root_pos.numpy(), f.root_pos.numpy(), atol=1e-5)
    np.testing.assert_allclose(sim.root_quat.numpy(), f.root_quat.numpy(), atol=1e-5)
    np.testing.assert_allclose(sim.joint_pos.numpy(), f.joint_pos.numpy(), atol=1e-5)
    # bodies from the sim's kinematics vs the library's FK of the same reference
    np.testing.assert_allclose(sim.body_pos_w[:, env.track_ids].numpy(), f.body_pos.numpy(), atol=1e-4)
    np.testing.assert_allclose(sim.root_lin_vel_w.numpy(), f.root_lin_vel.numpy(), atol=1e-4)
    # box clips hold their box at the reference pose; others park it
    assert env.object_assets == ("box",)
    assert sim.object_active[:, 0].tolist() == [False, True, False, True]
    np.testing.assert_allclose(sim.object_pos_w[[1, 3], 0].numpy(), f.object_pos[[1, 3], 0].numpy(), atol=1e-5)
    assert float(sim.object_pos_w[0, 0, 2]) > 2.0  # parked far above the floor, out of the way


def test_rsi_state_scores_near_perfect_tracking(env):
    clips, times = [0, 1, 2, 3], [0.5, 0.2, 1.0, 1.5]
    start(env, clips, times)
    ref = env.lib.query(torch.tensor(clips), torch.tensor(times))
    _, contrib, err, reasons = env._reward_and_terminations(ref)
    dt = env.dt
    for term in ("anchor_pos", "anchor_rot", "body_pos", "body_rot"):
        np.testing.assert_allclose(contrib[term].numpy() / (dt * env.weights[term]), 1.0, atol=1e-3, err_msg=term)
    assert float(err["body_pos"].max()) < 1e-3
    assert not torch.stack(list(reasons.values())).any()
    # object terms only where the reference object is active (box clips in their second half)
    active = err["object_mask"][:, 0].tolist()
    assert active == [False, False, False, True]
    np.testing.assert_allclose(contrib["object_pos"][3].item() / (dt * 0.5), 1.0, atol=1e-3)
    assert contrib["object_pos"][[0, 1, 2]].abs().max() == 0


def test_scene_clip_world_holds_its_scene(env):
    from chip.assets.scenes import get_scene

    start(env, [2, 0, 2, 1], [0.0, 0.0, 0.5, 0.0])
    scene = get_scene("room_000")
    k = scene.num_boxes
    mocap = env.sim.world.scene_mocap_ids
    pos = env.sim.mocap_pos[:, mocap]  # (N, K, 3)
    np.testing.assert_allclose(pos[0, :k].numpy(), scene.box_pos, atol=1e-5)
    np.testing.assert_allclose(pos[2, :k].numpy(), scene.box_pos, atol=1e-5)
    assert torch.all(pos[1, :, 2] < -5) and torch.all(pos[3, :, 2] < -5)  # no scene: all slots parked


def test_early_termination_fires_on_constructed_fall_only(env):
    clips, times = [0, 1, 2, 3], [0.5, 0.5, 0.5, 0.5]
    start(env, clips, times)
    f = env.lib.query(torch.tensor(clips), torch.tensor(times))
    low = f.root_pos[1:2].clone()
    low[:, 2] -= 0.4  # env 1: pelvis 0.4 m below its reference
    env.sim.reset(torch.tensor([1]), root_pos=low, root_quat=f.root_quat[1:2], joint_pos=f.joint_pos[1:2])
    _, _, _, reasons = env._reward_and_terminations(f)
    assert reasons["anchor_height"].tolist() == [False, True, False, False]
    assert not reasons["body_position"][[0, 2, 3]].any()


def test_time_out_at_clip_end_is_not_a_termination(env):
    start(env, [0, 1, 2, 3], [0.2, 1.975, 0.2, 0.2])  # env 1 one step before its end
    _, _, dones, extras = env.step(torch.zeros(4, 29))
    assert extras["time_outs"].tolist() == [False, True, False, False]
    assert not env.last_terminated[1]
    assert dones[1] and int(env.episode_length_buf[1]) == 0  # reset by RSI
    assert int(env.episode_length_buf[0]) == 1


def test_bad_world_terminates_its_episode(env):
    start(env, [0, 1, 2, 3], [0.2, 0.2, 0.2, 0.2])
    env.sim.qvel[2, 0] = float("nan")
    obs, reward, dones, _ = env.step(torch.zeros(4, 29))
    assert env.last_reasons["bad_world"].tolist() == [False, False, True, False]
    assert dones[2]
    assert all(torch.isfinite(v).all() for v in obs.values()) and torch.isfinite(reward).all()


def test_observation_groups(env):
    obs = env.get_observations()
    assert tuple(obs.keys()) == OBS_GROUPS
    dims = {k: v.shape[-1] for k, v in obs.items()}
    assert dims == {"proprio": 96, "reference": 239, "object": 22, "privileged": 379}
    start(env, [0, 1, 2, 3], [0.5, 1.5, 0.5, 1.5])
    obj = env.get_observations()["object"]
    assert obj[0].abs().max() == 0 and obj[2].abs().max() == 0  # no object in these clips
    assert obj[1].abs().max() > 0 and obj[3, -1] == 1.0  # box clip 3 at 1.5 s: reference object active


def test_nonfinite_action_fails_only_its_world(env):
    """NaN/inf actions: that world holds its pose, ends as bad_world, is counted; the others are untouched."""
    clips, times = [0, 1, 2, 3], [0.4, 0.4, 0.4, 0.4]
    u = 0.3 * torch.ones(4, 29)
    start(env, clips, times)
    ref_obs, ref_reward, _, _ = env.step(u)
    bad = u.clone()
    bad[1, 3], bad[3, 0] = float("nan"), float("inf")
    start(env, clips, times)
    before = int(env._bad_action_count)
    obs, reward, dones, _ = env.step(bad)
    assert env.last_reasons["bad_world"].tolist() == [False, True, False, True]
    assert dones[1] and dones[3] and reward[1] == 0 and reward[3] == 0
    assert int(env._bad_action_count) - before == 2
    for k in obs.keys():
        assert torch.isfinite(obs[k]).all()
        torch.testing.assert_close(obs[k][[0, 2]], ref_obs[k][[0, 2]], rtol=0, atol=0)
    torch.testing.assert_close(reward[[0, 2]], ref_reward[[0, 2]], rtol=0, atol=0)


def test_actions_are_clamped_to_the_documented_range(env):
    from chip.envs.tracking.env import ACTION_CLIP

    start(env, [0, 1, 2, 3], [0.4] * 4)
    env.step(torch.full((4, 29), 50.0))
    assert float(env.actions.max()) == ACTION_CLIP
    torch.testing.assert_close(
        env.sim.ctrl[:, :29] if env.sim.ctrl.shape[1] > 29 else env.sim.ctrl,
        env.targets_from_actions(torch.full((4, 29), ACTION_CLIP)),
    )


@pytest.mark.parametrize("when, expected", [("present", True), ("active", False)])
def test_drift_from_an_inactive_object_terminates_when_present(when, expected):
    """Box clip before the pick-up (m_o = 0): robot 0.6 m sideways of its reference, box where the clip has it."""
    lib = MotionLibrary(CLIPS, "cpu", progress=False)
    cfg = TrackingEnvConfig()
    cfg.terminations["object_position"].params["when"] = when
    env = TrackingEnv(cfg, lib, num_envs=2, device="cpu", seed=0)
    ids, clips, times = torch.arange(2), torch.tensor([1, 1]), torch.tensor([0.2, 0.2])  # box_stand, first half
    env.reset_to(ids, clips, times)
    f = env.lib.query(clips, times)
    moved = f.root_pos[1:2].clone()
    moved[:, 1] += 0.6
    env.sim.reset(
        torch.tensor([1]),
        root_pos=moved,
        root_quat=f.root_quat[1:2],
        joint_pos=f.joint_pos[1:2],
        object_pos=f.object_pos[1:2],
        object_quat=f.object_quat[1:2],
    )
    _, _, err, reasons = env._reward_and_terminations(f)
    assert not err["object_mask"].any()  # the reference object is not active yet
    assert reasons["object_position"].tolist() == [False, expected]
    assert not reasons["body_position"].any()  # the aligned pose is perfect: only the object check can fire


def test_motion_command_provides_the_typed_term_inputs(env):
    """``MotionCommand`` satisfies the ``TrackingCommand`` protocol the terms read, and ``metrics`` (logs,
    evaluation) is the NaN-free view of the same errors."""
    from chip.envs.commands import Command, TrackingCommand, TrackingErrors

    start(env, [0, 1, 2, 3], [0.5, 0.2, 1.0, 1.5])
    env.step(torch.zeros(env.num_envs, env.num_actions))
    c = env.command
    assert isinstance(c, Command) and isinstance(c, TrackingCommand)
    assert isinstance(c.raw_errors, TrackingErrors) and isinstance(c.errors, TrackingErrors)
    assert c.errors.body_pos.shape == (4, 14) and c.object_active.shape == c.object_present.shape == (4, 1)
    for name, value in c.errors.as_dict().items():
        assert c.metrics[name] is value, name
