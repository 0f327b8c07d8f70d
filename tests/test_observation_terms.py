"""Observation groups of several terms: each group lists its parts; a part is added, ablated or given noise by
one config entry (the layout against the recorded values: ``test_observation_reference``)."""

from __future__ import annotations

import pytest
import torch

from chip.envs.core import Env
from chip.envs.stand import StandCommand, StandEnvConfig
from chip.envs.term_config import TermConfig
from chip.robot import g1
from chip.utils.config import typed_config

J, B = g1.NUM_JOINTS, len(g1.TRACKING_BODIES)
PROPRIO = {
    "projected_gravity": 3,
    "base_lin_vel": 3,
    "base_ang_vel": 3,
    "joint_pos": J,
    "joint_vel": J,
    "last_action": J,
}
REFERENCE = {
    "ref_body_pos": 3 * B,
    "ref_body_rot6": 6 * B,
    "ref_body_lin_vel": 3 * B,
    "ref_body_ang_vel": 3 * B,
    "ref_joint_pos": J,
}


def root_height(env) -> torch.Tensor:  # (N, 1): a term added by the tests through the config only
    return env.sim.root_pos[:, 2:3]


def stand(cfg: StandEnvConfig, n: int = 2) -> Env:
    return Env(cfg, StandCommand(), num_envs=n, seed=0)


def test_groups_list_their_parts_with_their_widths():
    from chip.envs.tasks.config import TaskEnvConfig
    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.env import TrackingEnv
    from chip.motion.library import MotionLibrary
    from chip.motion.synthetic import synthetic_clip

    lib = MotionLibrary([synthetic_clip("trashcan", 1.0)], "cpu", progress=False)
    env = TrackingEnv(TrackingEnvConfig(sim_backend="mujoco"), lib, num_envs=1)
    groups = {g.name: dict(zip([t.name for t in g.terms], g.sizes)) for g in env.obs_groups.values()}
    assert groups == {
        "proprio": PROPRIO,
        "reference": REFERENCE,
        "object": {"object": 22},
        "privileged": {"privileged": 379},
    }
    assert env.obs_schema["proprio"] == {"terms": list(PROPRIO), "size": 96}
    for cfg in (TaskEnvConfig(), StandEnvConfig()):  # Stage III and the stand env: the same parts
        assert list(cfg.observations["proprio"]) == list(PROPRIO)


def test_a_term_added_by_one_config_line_extends_its_group():
    """Python: one entry; YAML or the command line: one line (``...root_height.func=<module>:<func>``)."""
    cfg = StandEnvConfig()
    cfg.observations["proprio"]["root_height"] = TermConfig(root_height)
    from_yaml = typed_config(
        StandEnvConfig, {"observations": {"proprio": {"root_height": {"func": f"{__name__}:root_height"}}}}
    )
    base = stand(StandEnvConfig()).get_observations()["proprio"]
    for c in (cfg, from_yaml):
        env = stand(c)
        obs = env.get_observations()["proprio"]
        assert env.obs_schema["proprio"] == {"terms": [*PROPRIO, "root_height"], "size": 97}
        assert torch.equal(obs[:, :96], base) and torch.equal(obs[:, 96], env.sim.root_pos[:, 2])


def test_a_part_is_ablated_or_given_noise_by_its_entry():
    full = stand(StandEnvConfig()).get_observations()["proprio"]
    cut = StandEnvConfig()
    del cut.observations["proprio"]["base_lin_vel"]
    env = stand(cut)
    assert env.obs_schema["proprio"]["size"] == 93
    assert torch.equal(env.get_observations()["proprio"], torch.cat((full[:, :3], full[:, 6:]), -1))

    noisy = StandEnvConfig()
    noisy.observations["proprio"]["joint_pos"].noise = 0.05
    obs = stand(noisy).get_observations()["proprio"]
    part = slice(9, 9 + J)  # joint_pos follows the three 3-D parts
    delta = obs[:, part] - full[:, part]
    assert 0 < delta.abs().max() <= 0.05 and delta.abs().min() > 0
    assert torch.equal(obs[:, :9], full[:, :9]) and torch.equal(obs[:, 9 + J :], full[:, 9 + J :])
    with pytest.raises(ValueError, match="observations.proprio.joint_pos.noise: expected >= 0"):
        noisy.observations["proprio"]["joint_pos"].noise = -1.0
        stand(noisy)
