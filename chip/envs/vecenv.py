"""The rsl-rl adapter: ``RslRlVecEnv(env)`` gives rsl-rl its ``VecEnv`` (rsl-rl stays out of the env core)."""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv


class RslRlVecEnv(VecEnv):
    """rsl-rl's view of a ``chip.envs.core.Env``; every other attribute is the wrapped env's (``unwrapped``)."""

    def __init__(self, env) -> None:
        self.unwrapped = env
        self.num_envs, self.num_actions = env.num_envs, env.num_actions
        self.max_episode_length, self.device, self.cfg = env.max_episode_length, env.device, env.cfg

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.unwrapped.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:  # in place: the env's CUDA graphs read this buffer
        self.unwrapped.episode_length_buf.copy_(value)

    def get_observations(self):
        return self.unwrapped.get_observations()

    def step(self, actions: torch.Tensor):
        return self.unwrapped.step(actions)

    def __getattr__(self, name: str):
        return getattr(self.unwrapped, name)
