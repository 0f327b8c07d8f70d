"""PPO data consistency on CPU: what rsl-rl stores with a transition is what the action was computed from.

The env's CUDA graphs return static buffers overwritten by every replay; ``static_outputs=True`` emulates that
on CPU, so the hand-off bug (rsl-rl storing s_{t+1} with a_t) shows up here without a GPU.
"""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from chip.algorithms.ppo import PPOConfig
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import TrackingEnv
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import synthetic_clip
from chip.stages.stage1 import ChipRunner, rsl_rl_config
from chip.utils.cuda_graph import GraphedFn

CLIPS = [
    synthetic_clip("locomotion", 2.0, speed=0.3, yaw=0.5, name="walk"),
    synthetic_clip("box_transport", 2.0, name="box_stand"),
    synthetic_clip("scene", 2.0, speed=0.2, yaw=-0.3, name="scene_walk", scene_id="room_000"),
    synthetic_clip("box_transport", 2.0, speed=0.3, yaw=1.0, name="box_walk"),
]
NUM_ENVS, HORIZON = 8, 6


def test_static_outputs_emulate_a_graph_replay():
    buf = torch.zeros(2)
    f = GraphedFn(lambda: {"x": buf + 1.0}, "cpu", static_outputs=True)
    first = f()
    buf += 10.0
    second = f()
    assert second["x"] is first["x"] and first["x"].tolist() == [11.0, 11.0]  # same buffer, overwritten


@pytest.fixture(scope="module")
def collected():
    """One rollout of a fresh PPO runner on an env whose graphs return static buffers (as on CUDA)."""
    torch.manual_seed(0)
    lib = MotionLibrary(CLIPS, "cpu", progress=False)
    env = TrackingEnv(TrackingEnvConfig(), lib, num_envs=NUM_ENVS, device="cpu", seed=0)
    for g in (env._graph_post, env._graph_next):
        g.static_outputs = True
    env._refresh()
    ppo = OmegaConf.structured(PPOConfig(num_steps_per_env=HORIZON, minibatch_size=NUM_ENVS * HORIZON))
    runner = ChipRunner(env, rsl_rl_config(ppo, NUM_ENVS, 10**9), log_dir=None, device="cpu", run_config={})
    alg, seen = runner.alg, []
    act = alg.act

    def recording_act(obs):
        seen.append(obs.clone())
        return act(obs)

    alg.act = recording_act
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(HORIZON):
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
    return runner, seen


def test_stored_observation_is_the_one_acted_on(collected):
    runner, seen = collected
    stored = runner.alg.storage.observations
    for t, obs in enumerate(seen):
        for k in obs.keys():
            torch.testing.assert_close(stored[t][k], obs[k], rtol=0, atol=0, msg=f"step {t}, group {k}")


def test_kl_before_update_is_zero(collected):
    """Recomputing the stored batch's action distribution with the unchanged policy gives KL 0."""
    runner, _ = collected
    alg, st = runner.alg, runner.alg.storage
    obs = st.observations.flatten(0, 1)
    with torch.inference_mode():
        alg.actor(obs, stochastic_output=True)
        params = alg.actor.output_distribution_params
        old = tuple(p.flatten(0, 1) for p in st.distribution_params)
        kl = alg.actor.get_kl_divergence(old, params)
        logp = alg.actor.get_output_log_prob(st.actions.flatten(0, 1))
    assert float(kl.abs().max()) < 1e-6
    torch.testing.assert_close(logp, st.actions_log_prob.flatten(0, 1).squeeze(-1), rtol=0, atol=1e-5)
