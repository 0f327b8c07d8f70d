"""Typed settings of the Stage-III task envs (``env.*`` of ``configs/train_stage3.yaml``) and each task's terms.

Reward weights are the paper's (supp. table "Observation components and reward weights"); every raw term is
multiplied by its weight and Δt by the env core. Values the paper leaves open are marked *choice* and listed
in docs/stage3.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from chip.envs.core import EnvConfig
from chip.envs.terms import TermConfig

TASKS = ("navigation", "relocation", "compositional")
RELOCATION_OBJECTS: tuple[str, ...] = ("box", "largetable", "plasticbox", "trashcan", "woodchair")
EPISODE_LENGTH_S = {"navigation": 10.0, "relocation": 15.0, "compositional": 25.0}  # choice


def shared_penalties() -> dict[str, TermConfig]:
    """Action rate −0.01, energy −1e-4 (Σ|τ q̇|), joint limit −0.1, undesired contact −0.1 (all tasks)."""
    return {"action_rate": TermConfig(weight=-0.01), "energy": TermConfig(weight=-1.0e-4),
            "joint_limit": TermConfig(weight=-0.1),
            "undesired_contacts": TermConfig(weight=-0.1, params={"threshold": 1.0})}  # fmt: skip


def navigation_rewards() -> dict[str, TermConfig]:
    return {"nav_pos": TermConfig(weight=4.0), "nav_improve": TermConfig(weight=2.0),
            "nav_still": TermConfig(weight=2.0, params={"sigma_v": 0.25, "sigma_q": 1.0}),  # σ: choice
            "nav_collision": TermConfig(weight=-10.0, params={"threshold": 1.0, "margin": 0.02}),
            "nav_root_velocity": TermConfig(weight=-10.0, params={"threshold": 2.0}),  # m/s: choice
            "nav_success": TermConfig(weight=50.0), "nav_failure": TermConfig(weight=-50.0)}  # fmt: skip


def relocation_rewards() -> dict[str, TermConfig]:
    return {"reloc_target": TermConfig(weight=4.0), "reloc_improve": TermConfig(weight=2.0),
            "reloc_success": TermConfig(weight=20.0), "reloc_failure": TermConfig(weight=-10.0)}  # fmt: skip


def task_rewards(task: str) -> dict[str, TermConfig]:
    """The reward entries of ``task`` (compositional: both tasks' terms, each gated by its phase)."""
    check_task(task)
    r = {}
    if task in ("navigation", "compositional"):
        r.update(navigation_rewards())
    if task in ("relocation", "compositional"):
        r.update(relocation_rewards())
    r.update(shared_penalties())
    return r


def task_terminations(task: str) -> dict[str, TermConfig]:
    """Fall (base below ``fall_height``), relocation success (held ``hold_s``), failed worlds."""
    check_task(task)
    t = {"fall": TermConfig(), "bad_world": TermConfig()}
    if task != "navigation":
        t["reloc_done"] = TermConfig()
    return t


def task_observations() -> dict[str, dict[str, TermConfig]]:
    """Groups: the prior's s^prop (``proprio``, Stage I's layout) and the critic's inputs."""
    return {"proprio": {"proprio": TermConfig()}, "privileged": {"task_privileged": TermConfig()},
            "goal": {"task_goal": TermConfig()}, "height": {"task_height": TermConfig()}}  # fmt: skip


def check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"task={task!r}; expected one of {list(TASKS)}")


@dataclass
class TaskEnvConfig(EnvConfig):
    """The core's settings plus the task command's; empty ``rewards``/``terminations`` = the task's defaults."""

    episode_length_s: float = 0.0  # 0 = the task's default (EPISODE_LENGTH_S)
    cuda_graph: bool = False  # choice: the task command's buffers were never captured on a GPU here
    split: str = "train"  # train: room_000..039, heldout: room_040..049 (disjoint)
    scenes: list[str] | None = None  # a subset of the split (tests); null = all rooms of the split
    objects: list[str] = field(default_factory=lambda: list(RELOCATION_OBJECTS))
    nav_distance: list[float] = field(default_factory=lambda: [1.5, 3.0])  # navigation target from the start
    reloc_distance: list[float] = field(default_factory=lambda: [1.0, 2.0])  # object target from its start
    comp_distance: list[float] = field(default_factory=lambda: [1.5, 3.0])  # compositional: start → object (choice)
    reloc_start_gap: list[float] = field(default_factory=lambda: [0.3, 0.8])  # relocation: start beyond reach (choice)
    success_radius: float = 0.15  # navigation success / target region d_th, relocation success [m]
    reach_margin: float = 0.45  # compositional switch: base within object xy radius + this [m] (choice)
    hold_s: float = 2.5  # relocation success: d_3D < success_radius for this long
    fall_height: float = 0.2  # base below this = failure (terminates)
    robot_clearance: float = 0.45  # pool points: free floor at least this far from furniture (choice)
    object_clearance_margin: float = 0.05  # object start/target: clearance ≥ its xy radius + this
    pool_points: int = 1024  # free-floor points per room
    text: bool | None = None  # relocation phase: δ_text = 1 with one of the four prompts; null = auto: on when the
    # Stage-II prior trained a text modality (its corpus held embeddings), never in navigation (chip.stages.stage3)
    rewards: dict[str, TermConfig] = field(default_factory=dict)
    terminations: dict[str, TermConfig] = field(default_factory=dict)
    observations: dict[str, dict[str, TermConfig]] = field(default_factory=task_observations)


def resolve(cfg: TaskEnvConfig, task: str) -> TaskEnvConfig:
    """``cfg`` with the task's defaults filled in (episode length, rewards, terminations)."""
    check_task(task)
    if not cfg.episode_length_s:
        cfg.episode_length_s = EPISODE_LENGTH_S[task]
    if not cfg.rewards:
        cfg.rewards = task_rewards(task)
    if not cfg.terminations:
        cfg.terminations = task_terminations(task)
    return cfg
