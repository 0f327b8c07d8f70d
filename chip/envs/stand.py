"""The stand env: no reference, every world starts (and restarts after a failed world) in the G1 stand keyframe
at rest; s^prop is its only observation and the failed world its only termination (a fall is measured, not
ended). What a Stage-II token does on its own is decoded here (``chip.eval.skills.decode_from_stand``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from chip.envs import common_terms as C
from chip.envs.core import Env, EnvConfig
from chip.envs.term_config import TermConfig


class StandCommand:
    """The command of the stand env: no target, no metrics, never finished."""

    def world_config(self, cfg, device: str):
        from chip.sim import WorldConfig

        return WorldConfig(self_collision=cfg.self_collision)

    def bind(self, env) -> None:
        self.env, self.metrics = env, {}

    def resample(self, env_ids: torch.Tensor, **args) -> dict[str, torch.Tensor]:
        return {}  # sim.reset's defaults: the stand keyframe, zero velocity

    def advance(self, dt: float) -> None:
        pass

    def next_target(self):
        return None

    def compute_metrics(self, target) -> None:
        self.metrics = {}

    def metrics_log(self) -> dict[str, torch.Tensor]:
        return {}

    def finished(self) -> torch.Tensor:
        return torch.zeros(self.env.num_envs, dtype=torch.bool, device=self.env.device)


@dataclass
class StandEnvConfig(EnvConfig):
    """The core settings of a Stage-II env (action scale, decimation, ...), no reward terms, s^prop only."""

    sim_backend: str = "mujoco"
    cuda_graph: bool = False
    rewards: dict[str, TermConfig] = field(default_factory=dict)
    terminations: dict[str, TermConfig] = field(default_factory=lambda: {"bad_world": TermConfig(C.bad_world)})
    observations: dict[str, dict[str, TermConfig]] = field(default_factory=lambda: {"proprio": C.proprio_terms()})


def stand_env(env_settings: dict, num_envs: int, duration_s: float, seed: int = 0) -> Env:
    """A stand ``Env`` on the CPU (C MuJoCo) with the core settings of a Stage-II run's ``env`` config
    (``action_scale``, ``decimation``, ``self_collision``); no time-out within ``duration_s``."""
    keep = {k: env_settings[k] for k in ("action_scale", "decimation", "self_collision") if k in env_settings}
    cfg = StandEnvConfig(episode_length_s=duration_s + 1.0, **keep)
    return Env(cfg, StandCommand(), num_envs, device="cpu", seed=seed)
