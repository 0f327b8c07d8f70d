"""Stage-I sanity baselines without a policy: kinematic playback (~0 error) and PD playback (how long open-loop PD
follows)."""

from __future__ import annotations

import pytest
import torch
from sanity_playback import PDPlayback, kinematic_playback

from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import TrackingEnv
from chip.eval.tracking import evaluate_tracking
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import random_clips, synthetic_clip

CLIPS = [
    synthetic_clip("locomotion", 2.0, speed=0.3, yaw=0.5, name="walk"),
    synthetic_clip("box_transport", 3.0, name="box_stand"),
    synthetic_clip("scene", 2.0, speed=0.2, yaw=-0.3, name="scene_walk", scene_id="room_000"),
    synthetic_clip("box_transport", 2.0, speed=0.3, yaw=1.0, name="box_walk"),
]


@pytest.fixture(scope="module")
def env():
    lib = MotionLibrary(CLIPS, "cpu", progress=False)
    cfg = TrackingEnvConfig(episode_length_s=10.0)
    return TrackingEnv(cfg, lib, num_envs=4, device="cpu", seed=0)


def test_kinematic_playback_has_no_error(env):
    out = kinematic_playback(env, step_s=0.25)
    assert out["frames"] == 8 + 12 + 8 + 8
    err = out["max_error"]
    assert err["body_pos"] < 1e-3 and err["anchor_pos"] < 1e-4 and err["body_rot"] < 1e-3
    assert err["body_lin_vel"] < 1e-2 and err["body_ang_vel"] < 1e-2
    assert err["terminated"] == 0


def test_pd_playback_of_a_standing_clip_is_not_terminated_at_once(env):
    """PD targets on the standing pose, no balance control: the G1 tips over after ~1.3 s (measured: 67 steps,
    body_position); a shorter survival means thresholds too tight or a wrong reference frame or timing."""
    report = evaluate_tracking(env, PDPlayback(env), 4, horizon_s=5.0)
    stand = next(e for e in report["episodes"] if e["clip"] == "box_stand")
    assert 50 <= stand["steps"] < 149 and stand["termination"] == "body_position"


def test_pd_playback_targets_the_next_reference_frame():
    """Oscillating joints (``random_clips``): the frame at t and the one at t + Δt differ by ~1e-2 rad."""
    lib = MotionLibrary(random_clips(2, 2.0, seed=3), "cpu", progress=False)
    env = TrackingEnv(TrackingEnvConfig(episode_length_s=10.0), lib, num_envs=2, device="cpu", seed=0)
    ids, t = torch.arange(2), torch.full((2,), 0.5)
    env.reset_to(ids, ids, t)
    target = env.targets_from_actions(PDPlayback(env)(env.get_observations()))
    assert (lib.query(ids, t + env.dt).joint_pos - lib.query(ids, t).joint_pos).abs().max() > 1e-3
    torch.testing.assert_close(target, lib.query(ids, t + env.dt).joint_pos, atol=1e-5, rtol=0)
