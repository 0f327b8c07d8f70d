"""Typed configuration of the Stage-I tracking environment (also the Hydra schema of ``env.*``).

Terms are config entries ``{name: TermConfig(func, weight, params)}`` (``chip.envs.terms``); the defaults
are the paper's (``RewardConfig``, ``TerminationConfig``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from chip.envs import common_terms as C
from chip.envs.core import EnvConfig
from chip.envs.term_config import TermConfig
from chip.envs.tracking import terms as T
from chip.envs.tracking.rewards import TERM_NAMES, RewardConfig
from chip.envs.tracking.terminations import TerminationConfig

# the rewards whose term is an RBF kernel of an error (parameter sigma), then the penalties: the paper's order
KERNEL_TERMS = (
    T.anchor_pos,
    T.anchor_rot,
    T.body_pos,
    T.body_rot,
    T.body_lin_vel,
    T.body_ang_vel,
    T.object_pos,
    T.object_rot,
)
PENALTY_TERMS = (C.action_rate, C.joint_limit, C.undesired_contacts)


def reward_terms(r: RewardConfig) -> dict[str, TermConfig]:
    """The Stage-I reward entries of the paper's table in its order (``TERM_NAMES``), named as their terms."""
    params = {f.__name__: {"sigma": getattr(r, f"sigma_{f.__name__}")} for f in KERNEL_TERMS}
    params["undesired_contacts"] = {"threshold": r.contact_threshold}
    terms = {f.__name__: f for f in KERNEL_TERMS + PENALTY_TERMS}
    return {k: TermConfig(terms[k], weight=getattr(r, f"w_{k}"), params=params.get(k, {})) for k in TERM_NAMES}


def termination_terms(t: TerminationConfig) -> dict[str, TermConfig]:
    """The Stage-I termination entries (``threshold <= 0`` disables one)."""
    return {
        "anchor_height": TermConfig(T.anchor_height, params={"threshold": t.anchor_height}),
        "body_position": TermConfig(T.body_position, params={"threshold": t.body_position}),
        "object_position": TermConfig(
            T.object_position, params={"threshold": t.object_position, "when": t.object_position_when}
        ),
        "bad_world": TermConfig(C.bad_world),
    }


def observation_groups() -> dict[str, dict[str, TermConfig]]:
    """Stage-I observation groups (layout in ``chip.envs.tracking.observations``): s^prop and the reference as
    their parts, each a term of its own name; the object slots and the critic's state one term each."""
    return {
        "proprio": C.proprio_terms(),
        "reference": {f.__name__: TermConfig(f) for f in T.REFERENCE_PARTS},
        "object": {"object": TermConfig(T.object_)},
        "privileged": {"privileged": TermConfig(T.privileged)},
    }


@dataclass
class TrackingEnvConfig(EnvConfig):
    """Stage-I tracking env settings: the core's plus the motion command's and the Stage-I terms."""

    obs_objects: int = 1  # object slots K in the observation (fixed so all experts share one o^E layout)
    scene_boxes: int = 0  # furniture slots per world; 0 = as many as the expert's largest scene needs
    rewards: dict[str, TermConfig] = field(default_factory=lambda: reward_terms(RewardConfig()))
    terminations: dict[str, TermConfig] = field(default_factory=lambda: termination_terms(TerminationConfig()))
    observations: dict[str, dict[str, TermConfig]] = field(default_factory=observation_groups)
