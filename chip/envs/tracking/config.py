"""Typed configuration of the Stage-I tracking environment (also the Hydra schema of ``env.*``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from chip.envs.tracking.rewards import RewardConfig
from chip.envs.tracking.terminations import TerminationConfig


@dataclass
class TrackingEnvConfig:
    """Stage-I tracking env settings; defaults follow the paper (200 Hz physics, 50 Hz control)."""

    action_scale: float = 1.0  # PD offset per unit action in units of τ_max/k_p (chip.envs.actions; mjlab: 0.25)
    decimation: int = 4  # physics steps per control step (Δt = 4 × 0.005 s)
    episode_length_s: float = 20.0  # episode cap [s]; reaching it (or the clip end) is a bootstrapped time-out
    obs_objects: int = 1  # object slots K in the observation (fixed so all experts share one o^E layout)
    scene_boxes: int = 0  # furniture slots per world; 0 = as many as the expert's largest scene needs
    self_collision: bool = False  # robot-robot contacts (also feed P_contact when on)
    cuda_graph: bool = True  # on CUDA, replay the per-step reward/observation tensor work as CUDA graphs
    failure_log_interval: int = 24  # control steps between reads of sim.failure_counts (each read syncs)
    reward: RewardConfig = field(default_factory=RewardConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)
