"""The env core: a toy task env is one command class + one config; obs schema without stepping; object slots
follow the clip in a world holding all five object assets."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest
import torch

from chip.envs.common_terms import bad_world, proprio
from chip.envs.core import Env, EnvConfig
from chip.envs.term_config import TermConfig
from chip.envs.tracking import observations as O
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import TrackingEnv
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import synthetic_clip
from chip.robot import g1

OBJECT_CATEGORIES = {
    "box_transport": "box",
    "trashcan": "trashcan",
    "plasticbox": "plasticbox",
    "largetable": "largetable",
    "woodchair": "woodchair",
}


# ------------------------------------------------------------------ a toy task: stand at a base height
def base_height(env, sigma: float) -> torch.Tensor:  # (N,)
    return torch.exp(-torch.square(env.command.height_error / sigma))  # a typed property of the command


class StandCommand:
    """Stand still; the goal is the pelvis height ``height``."""

    def __init__(self, height: float = float(g1.STAND_ROOT_POS[2])) -> None:
        self.height = height

    def world_config(self, cfg, device):
        from chip.sim import WorldConfig

        return WorldConfig(self_collision=cfg.self_collision)

    def bind(self, env) -> None:
        self.env = env
        self.goal = torch.full((env.num_envs,), self.height, device=env.device)

    def resample(self, env_ids):
        e, dev = env_ids.numel(), self.env.device
        return dict(
            root_pos=torch.as_tensor(g1.STAND_ROOT_POS, dtype=torch.float32, device=dev).expand(e, 3),
            root_quat=torch.tensor([[1.0, 0.0, 0.0, 0.0]], device=dev).expand(e, 4),
            joint_pos=torch.as_tensor(g1.DEFAULT_JOINT_POS, dtype=torch.float32, device=dev).expand(e, -1),
        )

    def advance(self, dt: float) -> None:
        pass

    def next_target(self):
        return self.goal

    def compute_metrics(self, goal) -> None:
        self.height_error = torch.nan_to_num(self.env.sim.root_pos[:, 2] - goal)  # (N,)
        self.metrics = {"height_error": self.height_error}

    def metrics_log(self):
        return {"Error/height": self.height_error.abs().mean()}

    def finished(self):
        return torch.zeros(self.env.num_envs, dtype=torch.bool, device=self.env.device)


@dataclass
class StandEnvConfig(EnvConfig):
    episode_length_s: float = 1.0
    rewards: dict = field(
        default_factory=lambda: {"base_height": TermConfig(base_height, weight=1.0, params={"sigma": 0.1})}
    )
    terminations: dict = field(default_factory=lambda: {"bad_world": TermConfig(bad_world)})
    observations: dict = field(default_factory=lambda: {"proprio": {"proprio": TermConfig(proprio)}})


def test_toy_task_env_is_one_command_and_one_config():
    env = Env(StandEnvConfig(), StandCommand(), num_envs=2)
    assert env.obs_schema == {"proprio": {"terms": ["proprio"], "size": 96}}
    obs, reward, dones, extras = env.step(torch.zeros(2, env.num_actions))
    assert obs["proprio"].shape == (2, 96)
    assert torch.all(reward > 0.9 * env.dt)  # standing at the goal height from the start
    assert set(extras["log"]) >= {"Reward/base_height", "Error/height", "Termination/bad_world"}
    for _ in range(env.max_episode_length - 1):
        obs, reward, dones, extras = env.step(torch.zeros(2, env.num_actions))
    assert dones.all() and extras["time_outs"].all()  # the episode cap is the core's, not the command's


def test_history_length_keeps_a_terms_last_values_oldest_first_and_refills_after_a_reset():
    """The core's ``history_length`` (mjlab's): group ``hist`` = the last 3 values of ``proprio``; the reference is
    the sequence of plain ``proprio`` observations of the same env (a new episode: its first value 3 times)."""
    h = 3
    cfg = StandEnvConfig(
        episode_length_s=0.1,
        observations={  # 5 control steps per episode
            "now": {"proprio": TermConfig(proprio)},
            "hist": {"proprio": TermConfig(proprio, history_length=h)},
        },
    )
    env = Env(cfg, StandCommand(), num_envs=2)
    assert env.obs_schema["hist"] == {"terms": ["proprio"], "size": h * 96}
    obs = env.get_observations()
    frames = [obs["now"]] * h  # a new episode starts with its first frame H times
    torch.testing.assert_close(obs["hist"], torch.cat(frames[-h:], -1))
    g = torch.Generator().manual_seed(0)
    for step in range(7):
        obs, _, dones, _ = env.step(0.3 * torch.randn(2, env.num_actions, generator=g))
        if dones.any():  # the cap (5 steps) restarts both envs: their histories refill with the new first frame
            assert dones.all() and step == 4
            frames = [obs["now"]] * h
        else:
            frames.append(obs["now"])
        torch.testing.assert_close(obs["hist"], torch.cat(frames[-h:], -1))
    again = env.reset_and_observe(torch.zeros(0, dtype=torch.long))  # a refresh without a step: no push
    torch.testing.assert_close(again["hist"], torch.cat(frames[-h:], -1))
    with pytest.raises(ValueError, match=r"observations.hist.proprio.history_length: expected an integer >= 0"):
        Env(
            StandEnvConfig(observations={"hist": {"proprio": TermConfig(proprio, history_length=-1)}}),
            StandCommand(),
            1,
        )


def test_an_env_without_reward_terms_rewards_zero():
    """The stand env of ``chip.envs.stand`` (what a Stage-II token does alone) has no reward term: reward 0."""
    from chip.envs.stand import stand_env

    env = stand_env({}, num_envs=2, duration_s=0.1)
    _, reward, dones, extras = env.step(torch.zeros(2, env.num_actions))
    assert torch.equal(reward, torch.zeros(2)) and not dones.any()
    assert not [k for k in extras["log"] if k.startswith("Reward/")]


def test_a_term_is_its_function_stored_as_module_function():
    """The entry holds the function (as ``"module:function"``, what a saved config records), resolved at binding;
    a reference that does not resolve, or none, is refused naming the entry."""
    entry = TermConfig(base_height, params={"sigma": 0.1})
    assert entry.func == f"{__name__}:base_height"
    assert Env(StandEnvConfig(rewards={"h": entry}), StandCommand(), 1).reward_terms[0].func is base_height
    for func, why in ((f"{__name__}:base_hieght", "does not resolve"), (None, "expected the term's function")):
        with pytest.raises(ValueError, match=f"rewards.h.func=.*{why}"):
            Env(StandEnvConfig(rewards={"h": TermConfig(func)}), StandCommand(), num_envs=1)
    with pytest.raises(ValueError, match="define it at module level"):
        TermConfig(lambda env: env.failed)


# ------------------------------------------------------------------ object slots follow the clip
@pytest.fixture(scope="module")
def mixed_env():
    clips = [synthetic_clip(cat, 2.0, yaw=0.3 * i, name=cat) for i, cat in enumerate(OBJECT_CATEGORIES)]
    lib = MotionLibrary(clips, "cpu", progress=False)
    return TrackingEnv(TrackingEnvConfig(), lib, num_envs=len(clips), device="cpu", seed=0)


def test_schema_sizes_are_known_without_stepping(mixed_env):
    obs = mixed_env.get_observations()
    assert {g: s["size"] for g, s in mixed_env.obs_schema.items()} == {k: v.shape[-1] for k, v in obs.items()}
    assert mixed_env.obs_schema["object"] == {"terms": ["object"], "size": 22}


def test_object_slot_zero_holds_the_clips_own_object(mixed_env):
    env, n = mixed_env, mixed_env.num_envs
    assert sorted(env.object_assets) == sorted(OBJECT_CATEGORIES.values())  # every world holds all five
    clips, times = torch.arange(n), torch.full((n,), 1.5)  # second half: the clip's object is active
    obs = env.reset_to(torch.arange(n), clips, times)["object"]  # (N, 22)
    ref = env.lib.query(clips, times + env.dt)
    anchor_pos, anchor_quat = env.sim.body_pos_w[:, 0], env.sim.body_quat_w[:, 0]
    slot = torch.tensor([env.object_assets.index(a) for a in OBJECT_CATEGORIES.values()])  # each clip's world slot
    sim_pos, sim_quat = env.sim.object_pos_w[torch.arange(n), slot], env.sim.object_quat_w[torch.arange(n), slot]
    want = O.object_obs(
        anchor_pos,
        anchor_quat,
        ref.object_pos[:, :1],
        ref.object_quat[:, :1],
        ref.object_lin_vel[:, :1],
        sim_pos[:, None],
        sim_quat[:, None],
        ref.object_active[:, :1],
        torch.ones(n, 1, dtype=torch.bool),
    )
    torch.testing.assert_close(obs, want, rtol=1e-5, atol=1e-5)
    assert torch.all(obs[:, :3].norm(dim=-1) > 0.3) and torch.all(obs[:, -1] == 1.0)  # every clip sees its object


def test_committed_checkpoints_load_and_fit_the_schema(mixed_env):
    """The committed checkpoints/*/policy.pt load, their saved ``env`` config is the current layout as it is, and
    their ``obs_schema`` fits the env's."""
    from pathlib import Path

    from omegaconf import OmegaConf

    from chip.stages.stage1 import schema_mismatch
    from chip.utils.checkpoint import load_checkpoint

    paths = sorted(Path(__file__).parents[1].glob("checkpoints/*/policy.pt"))
    assert paths, "checkpoints/<expert>/policy.pt are committed: this test checks they still load"
    for path in paths:
        ckpt = load_checkpoint(path, "chip.stage1")
        env = OmegaConf.merge(OmegaConf.structured(TrackingEnvConfig), ckpt["config"]["env"])
        cfg = OmegaConf.to_object(env)
        assert cfg.rewards["body_pos"].weight == 1.0 and cfg.rewards["body_pos"].params == {"sigma": 0.3}
        assert cfg.terminations["object_position"].params == {"threshold": 0.5, "when": "present"}
        assert schema_mismatch(ckpt["obs_schema"], mixed_env.obs_schema) is None
    wrong = {**mixed_env.obs_schema, "object": {"terms": ["object"], "size": 44}}
    assert "object" in schema_mismatch(ckpt["obs_schema"], wrong)


def test_chip_ppo_lives_in_algorithms_and_old_paths_resolve():
    from rsl_rl.utils import resolve_callable

    import chip.stages.stage1 as stage1
    from chip.algorithms.ppo import ChipPPO

    assert resolve_callable("chip.algorithms.ppo:ChipPPO") is ChipPPO is stage1.ChipPPO
    assert (
        stage1.rsl_rl_config(
            stage1.PPOConfig()
            if hasattr(stage1, "PPOConfig")
            else __import__("chip.algorithms.ppo", fromlist=["PPOConfig"]).PPOConfig(),
            4,
            1,
        )["algorithm"]["class_name"]
        is ChipPPO
    )
