"""Typed configuration of the Stage-I tracking environment (also the Hydra schema of ``env.*``).

Terms are config entries ``{name: TermConfig(weight, params)}`` (``chip.envs.terms``); the defaults are the
paper's (``RewardConfig``, ``TerminationConfig``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from chip.envs.core import EnvConfig
from chip.envs.term_config import TermConfig
from chip.envs.tracking.rewards import TERM_NAMES, RewardConfig
from chip.envs.tracking.terminations import TerminationConfig

# the rewards whose term is an RBF kernel of an error (parameter sigma)
KERNEL_TERMS = ("anchor_pos", "anchor_rot", "body_pos", "body_rot", "body_lin_vel", "body_ang_vel",
                "object_pos", "object_rot")  # fmt: skip


def reward_terms(r: RewardConfig) -> dict[str, TermConfig]:
    """The Stage-I reward entries of the paper's table, in its order (``TERM_NAMES``)."""
    params = {k: {"sigma": getattr(r, f"sigma_{k}")} for k in KERNEL_TERMS}
    params["undesired_contacts"] = {"threshold": r.contact_threshold}
    return {k: TermConfig(weight=getattr(r, f"w_{k}"), params=params.get(k, {})) for k in TERM_NAMES}


def termination_terms(t: TerminationConfig) -> dict[str, TermConfig]:
    """The Stage-I termination entries (``threshold <= 0`` disables one)."""
    return {
        "anchor_height": TermConfig(params={"threshold": t.anchor_height}),
        "body_position": TermConfig(params={"threshold": t.body_position}),
        "object_position": TermConfig(params={"threshold": t.object_position, "when": t.object_position_when}),
        "bad_world": TermConfig(),
    }


def observation_groups() -> dict[str, dict[str, TermConfig]]:
    """Stage-I observation groups, one term each (layout in ``chip.envs.tracking.observations``)."""
    return {g: {g: TermConfig()} for g in ("proprio", "reference", "object", "privileged")}


@dataclass
class TrackingEnvConfig(EnvConfig):
    """Stage-I tracking env settings: the core's plus the motion command's and the Stage-I terms."""

    obs_objects: int = 1  # object slots K in the observation (fixed so all experts share one o^E layout)
    scene_boxes: int = 0  # furniture slots per world; 0 = as many as the expert's largest scene needs
    rewards: dict[str, TermConfig] = field(default_factory=lambda: reward_terms(RewardConfig()))
    terminations: dict[str, TermConfig] = field(default_factory=lambda: termination_terms(TerminationConfig()))
    observations: dict[str, dict[str, TermConfig]] = field(default_factory=observation_groups)
