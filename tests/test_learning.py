"""Learning test (CPU, ~2 min): PPO on a standing clip makes the deterministic policy stay up longer.

Untrained, the tanh mean is ~0, i.e. PD targets on the default pose: the G1 tips over after ~1.3 s (67 steps,
``test_sanity_baselines``). Measured on the 2-core dev box: 100 iterations → 181 steps, 182 → the whole
10 s clip (499 steps, 0.036 m MPJPE). The test trains ``ITERATIONS`` (measured: 64 → 86 steps) and asserts the survival
grew by a quarter.
"""

from __future__ import annotations

import torch
from omegaconf import OmegaConf

from chip.algorithms.ppo import PPOConfig
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import TrackingEnv
from chip.eval.tracking import evaluate_tracking
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import synthetic_clip
from chip.stages.stage1 import ChipRunner, rsl_rl_config

NUM_ENVS, ITERATIONS = 64, 40


def survival(env, runner) -> int:
    policy = runner.get_inference_policy("cpu")
    report = evaluate_tracking(env, lambda obs: policy(obs), 1, horizon_s=10.0)
    return report["episodes"][0]["steps"]


def test_ppo_keeps_a_standing_clip_up_longer(tmp_path):
    torch.manual_seed(0)
    lib = MotionLibrary([synthetic_clip("locomotion", 10.0, name="stand")], "cpu", progress=False)
    # measured on MuJoCo-Warp (64 -> 86); on the C MuJoCo backend the same 40 iterations gave 64 -> 73
    cfg = TrackingEnvConfig(episode_length_s=11.0, sim_backend="warp")
    env = TrackingEnv(cfg, lib, num_envs=NUM_ENVS, device="cpu", seed=0)
    ppo = OmegaConf.structured(PPOConfig())
    runner = ChipRunner(env, rsl_rl_config(ppo, NUM_ENVS, 10**9), log_dir=None, device="cpu", run_config={})
    before = survival(env, runner)
    env.reset_envs(torch.arange(NUM_ENVS))
    env._refresh()
    runner.learn(ITERATIONS)
    after = survival(env, runner)
    assert before < 80, before  # the untrained policy is the passive-PD baseline
    assert after >= 1.25 * before, (before, after)  # measured: 64 -> 86 steps
