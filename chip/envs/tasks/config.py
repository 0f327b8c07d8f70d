"""Typed settings shared by the Stage-III task envs (``env.*`` of ``configs/train_stage3.yaml``) and the reward
groups the tasks compose (a task's own settings: its ``TaskConfig``, ``chip.envs.tasks.registry``).

Reward weights are the paper's (supp. table "Observation components and reward weights"); every raw term is
multiplied by its weight and Δt by the env core. Values the paper leaves open are marked *choice* and listed
in docs/stage3.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from chip.envs import common_terms
from chip.envs.common_terms import proprio_terms
from chip.envs.core import EnvConfig
from chip.envs.term_config import TermConfig

RELOCATION_OBJECTS: tuple[str, ...] = ("box", "largetable", "plasticbox", "trashcan", "woodchair")
# the task terms by "module:function" (that module imports the task command, which imports this config)
TASK_TERMS = "chip.envs.tasks.terms:"


def shared_penalties() -> dict[str, TermConfig]:
    """Action rate −0.01, energy −1e-4 (Σ|τ q̇|), joint limit −0.1, undesired contact −0.1 (all tasks)."""
    return {
        "action_rate": TermConfig(common_terms.action_rate, weight=-0.01),
        "energy": TermConfig(TASK_TERMS + "energy", weight=-1.0e-4),
        "joint_limit": TermConfig(common_terms.joint_limit, weight=-0.1),
        "undesired_contacts": TermConfig(common_terms.undesired_contacts, weight=-0.1, params={"threshold": 1.0}),
    }


def navigation_rewards() -> dict[str, TermConfig]:
    return {
        "nav_pos": TermConfig(TASK_TERMS + "nav_pos", weight=4.0),
        "nav_improve": TermConfig(TASK_TERMS + "nav_improve", weight=2.0),
        "nav_still": TermConfig(
            TASK_TERMS + "nav_still", weight=2.0, params={"sigma_v": 0.25, "sigma_q": 1.0}
        ),  # σ: choice
        "nav_collision": TermConfig(
            TASK_TERMS + "nav_collision", weight=-10.0, params={"threshold": 1.0, "margin": 0.02}
        ),
        "nav_root_velocity": TermConfig(
            TASK_TERMS + "nav_root_velocity", weight=-10.0, params={"threshold": 2.0}
        ),  # m/s: choice
        "nav_success": TermConfig(TASK_TERMS + "nav_success", weight=50.0),
        "nav_failure": TermConfig(TASK_TERMS + "nav_failure", weight=-50.0),
    }


def relocation_rewards() -> dict[str, TermConfig]:
    return {
        "reloc_target": TermConfig(TASK_TERMS + "reloc_target", weight=4.0),
        "reloc_improve": TermConfig(TASK_TERMS + "reloc_improve", weight=2.0),
        "reloc_success": TermConfig(TASK_TERMS + "reloc_success", weight=20.0),
        "reloc_failure": TermConfig(TASK_TERMS + "reloc_failure", weight=-10.0),
    }


def base_terminations() -> dict[str, TermConfig]:
    """Fall (base below ``fall_height``) and failed worlds: every task's; a relocation phase adds ``reloc_done``."""
    return {"fall": TermConfig(TASK_TERMS + "fall"), "bad_world": TermConfig(common_terms.bad_world)}


def task_observations() -> dict[str, dict[str, TermConfig]]:
    """Groups: the prior's s^prop (``proprio``, Stage I's layout) and the critic's inputs."""
    return {
        "proprio": proprio_terms(),
        "privileged": {"task_privileged": TermConfig(TASK_TERMS + "task_privileged")},
        "goal": {"task_goal": TermConfig(TASK_TERMS + "task_goal")},
        "height": {"task_height": TermConfig(TASK_TERMS + "task_height")},
    }


@dataclass
class TaskEnvConfig(EnvConfig):
    """The core's settings plus the task command's; empty ``rewards``/``terminations`` = the task's defaults."""

    episode_length_s: float = 0.0  # 0 = the task's (its TaskConfig.episode_length_s)
    cuda_graph: bool = False  # choice: the task command's buffers were never captured on a GPU here
    split: str = "train"  # train: room_000..039, heldout: room_040..049 (disjoint)
    scenes: list[str] | None = None  # a subset of the split (tests); null = all rooms of the split
    objects: list[str] = field(default_factory=lambda: list(RELOCATION_OBJECTS))
    success_radius: float = 0.15  # navigation success / target region d_th, relocation success [m]
    fall_height: float = 0.2  # base below this = failure (terminates)
    robot_clearance: float = 0.45  # pool points: free floor at least this far from furniture (choice)
    object_clearance_margin: float = 0.05  # object start/target: clearance ≥ its xy radius + this
    pool_points: int = 1024  # free-floor points per room
    text: bool | None = None  # relocation phase: δ_text = 1 with one of the four prompts; null = auto: on when the
    # Stage-II prior trained a text modality (its corpus held embeddings), never in navigation (chip.stages.stage3)
    rewards: dict[str, TermConfig] = field(default_factory=dict)
    terminations: dict[str, TermConfig] = field(default_factory=dict)
    observations: dict[str, dict[str, TermConfig]] = field(default_factory=task_observations)


def resolve(cfg: TaskEnvConfig, task_cfg) -> TaskEnvConfig:
    """``cfg`` with the task's (``task_cfg``, a ``TaskConfig``) episode length, rewards and terminations where
    ``cfg`` leaves them open."""
    if not cfg.episode_length_s:
        cfg.episode_length_s = task_cfg.episode_length_s
    if not cfg.rewards:
        cfg.rewards = dict(task_cfg.rewards)
    if not cfg.terminations:
        cfg.terminations = dict(task_cfg.terminations)
    return cfg
