"""The compositional task (paper supp., "Downstream Tasks"): navigate to the object, then relocate it — composed
of the navigation and relocation phases (their rewards, the scripted switch, both success criteria)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from chip.envs.tasks.command import NAV, RELOC, EpisodeEnd, Placement, TaskCommand
from chip.envs.tasks.config import navigation_rewards, relocation_rewards, shared_penalties
from chip.envs.tasks.navigation import navigation_outcome
from chip.envs.tasks.registry import TaskConfig, register_task
from chip.envs.tasks.relocation import relocation_outcome, relocation_terminations


@dataclass
class CompositionalConfig(TaskConfig):
    episode_length_s: float = 25.0  # choice
    hold_s: float = 2.5
    reloc_distance: list[float] = field(default_factory=lambda: [1.0, 2.0])  # object target from its start [m]
    comp_distance: list[float] = field(default_factory=lambda: [1.5, 3.0])  # start → object [m] (choice)
    reach_margin: float = 0.45  # the switch: base within the object's xy radius + this [m] (choice)
    rewards: dict = field(
        default_factory=lambda: {**navigation_rewards(), **relocation_rewards(), **shared_penalties()}
    )  # each gated by its phase
    terminations: dict = field(default_factory=relocation_terminations)
    table_column: str = "Compositional"
    report_collisions: bool = True


@register_task("compositional", CompositionalConfig)
class CompositionalCommand(TaskCommand):
    """Phase 0 walks to the object (reach radius = its xy radius + ``reach_margin``); the step the base first
    enters it switches to phase 1 for good (the scripted state machine)."""

    uses_objects = True
    start_phase = NAV

    def place(self, env_ids, points, admissible, clearance, generator) -> Placement:
        c = self.task_cfg
        return self.place_object(
            points, admissible, clearance, generator, c.reloc_distance, lambda r: tuple(c.comp_distance), c.reach_margin
        )

    def navigation_goal(self, target_xy: torch.Tensor, obj_pos: torch.Tensor) -> torch.Tensor:
        return obj_pos[:, :2]

    def next_phase(self, phase: torch.Tensor, nav_success: torch.Tensor) -> torch.Tensor:
        return torch.where(nav_success, RELOC, phase)

    def outcome(self, ep: EpisodeEnd) -> tuple[torch.Tensor, torch.Tensor]:
        """Success: the navigation phase completed *and* the relocation criterion; Dist: the relocation's."""
        nav_ok, _ = navigation_outcome(ep)
        reloc_ok, dist = relocation_outcome(ep)
        return nav_ok & reloc_ok, dist
