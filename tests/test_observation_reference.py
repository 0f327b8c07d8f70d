"""The observation groups against values recorded before the groups were split into their parts
(``tests/fixtures/obs_reference.npz``, written by ``record()`` on commit adfc634): every group's concatenated
layout, after reset and a few steps, and the committed experts' actions on it are bit-identical."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).parents[1]
FIXTURE = Path(__file__).parent / "fixtures" / "obs_reference.npz"
EXPERTS = ("trashcan", "locomotion")
STEPS = 3


def tracking_env():
    """Two worlds (a trashcan and a locomotion clip) with the prior's context and a 2-frame history."""
    from chip.context import BPS
    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.context import context_schema
    from chip.envs.tracking.env import TrackingEnv
    from chip.motion.library import MotionLibrary
    from chip.motion.synthetic import synthetic_clip

    clips = [synthetic_clip("trashcan", 2.0, name="t"), synthetic_clip("locomotion", 2.0, yaw=0.4, name="l")]
    lib = MotionLibrary(clips, "cpu", progress=False)
    schema = dataclasses.replace(context_schema(lib), bps=(8,))
    env = TrackingEnv(
        TrackingEnvConfig(sim_backend="mujoco"),
        lib,
        num_envs=2,
        device="cpu",
        seed=0,
        context=(schema, BPS(n_points=8, seed=0), 1.0),
        history=2,
    )
    env.reset_to(torch.arange(2), torch.arange(2), torch.tensor([1.2, 0.3]))  # the trashcan active: m_o = 1
    return env


def task_env():
    from chip.envs.tasks.config import TaskEnvConfig
    from chip.envs.tasks.env import make_task_env

    cfg = TaskEnvConfig(scenes=["room_000"], pool_points=64, sim_backend="mujoco")
    return make_task_env("navigation", cfg, 2, "cpu", 0)


def rollout(env, prefix: str) -> dict[str, np.ndarray]:
    """``{prefix/group/t: obs}`` after reset (t = 0) and ``STEPS`` fixed actions (with each step's reward and
    dones); the experts' actions on the tracking env's observations (``{prefix/act_<expert>/t}``)."""
    policies = {}
    if prefix == "tracking":
        from chip.policies import Policy

        policies = {e: Policy.from_checkpoint(ROOT / "checkpoints" / e / "policy.pt") for e in EXPERTS}
    gen = torch.Generator().manual_seed(0)
    obs, out = env.get_observations(), {}
    for t in range(STEPS + 1):
        out.update({f"{prefix}/{g}/{t}": v.numpy().copy() for g, v in obs.items()})
        out.update({f"{prefix}/act_{e}/{t}": p.act(obs).numpy().copy() for e, p in policies.items()})
        action = 0.3 * torch.randn(env.num_envs, env.num_actions, generator=gen)
        obs, reward, dones = env.step(action)[:3]
        out[f"{prefix}/reward/{t}"], out[f"{prefix}/dones/{t}"] = reward.numpy().copy(), dones.numpy().copy()
    return out


def record() -> None:
    """Run once, before the split: ``python -c "import tests.test_observation_reference as t; t.record()"``"""
    torch.manual_seed(0)
    np.savez_compressed(FIXTURE, **rollout(tracking_env(), "tracking"), **rollout(task_env(), "task"))


@pytest.fixture(scope="module")
def recorded():
    return dict(np.load(FIXTURE))


@pytest.mark.parametrize("prefix, make", [("tracking", tracking_env), ("task", task_env)])
def test_groups_are_bit_identical_to_the_recorded_layout(recorded, prefix, make):
    torch.manual_seed(0)
    now = rollout(make(), prefix)
    want = {k: v for k, v in recorded.items() if k.startswith(prefix + "/")}
    assert sorted(now) == sorted(want)
    for k, v in want.items():
        assert now[k].shape == v.shape and now[k].tobytes() == v.tobytes(), k  # bit for bit (also -0.0)


@pytest.mark.parametrize("expert", EXPERTS)
def test_committed_experts_build_their_env_from_their_own_config(expert):
    """As ``eval.py stage=1`` does: the env of the checkpoint's saved ``env`` config binds every term and has
    the checkpoint's ``obs_schema``, parts included."""
    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.env import TrackingEnv
    from chip.motion.library import MotionLibrary
    from chip.motion.synthetic import synthetic_clip
    from chip.utils.checkpoint import load_checkpoint
    from chip.utils.config import typed_config

    ckpt = load_checkpoint(ROOT / "checkpoints" / expert / "policy.pt", "chip.stage1")
    cfg = typed_config(TrackingEnvConfig, {**ckpt["config"]["env"], "sim_backend": "mujoco"})
    lib = MotionLibrary([synthetic_clip("trashcan", 1.0)], "cpu", progress=False)
    env = TrackingEnv(cfg, lib, num_envs=1)
    assert env.obs_schema == ckpt["obs_schema"] and len(env.reward_terms) == 11
    assert ckpt["obs_schema"]["proprio"]["terms"][0] == "projected_gravity"
