"""Scene navigation (paper supp., "Downstream Tasks"): walk to a planar target among furniture and stop there."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from chip.envs.tasks.command import NAV, EpisodeEnd, Placement, TaskCommand
from chip.envs.tasks.config import base_terminations, navigation_rewards, shared_penalties
from chip.envs.tasks.registry import TaskConfig, register_task


@dataclass
class NavigationConfig(TaskConfig):
    episode_length_s: float = 10.0  # choice
    nav_distance: list[float] = field(default_factory=lambda: [1.5, 3.0])  # target from the start [m]
    rewards: dict = field(default_factory=lambda: {**navigation_rewards(), **shared_penalties()})
    terminations: dict = field(default_factory=base_terminations)
    table_column: str = "Scene Nav."
    report_collisions: bool = True


def navigation_outcome(ep: EpisodeEnd) -> tuple[torch.Tensor, torch.Tensor]:
    """Success: the target region (xy, ``success_radius``) reached and no fall; Dist: final base → target xy."""
    return ep.reached & ~ep.fell, ep.d_nav


@register_task("navigation", NavigationConfig)
class NavigationCommand(TaskCommand):
    uses_objects = False
    start_phase = NAV

    def place(self, env_ids, points, admissible, clearance, generator) -> Placement:
        return self.place_navigation(points, admissible, generator, self.task_cfg.nav_distance)

    def outcome(self, ep: EpisodeEnd) -> tuple[torch.Tensor, torch.Tensor]:
        return navigation_outcome(ep)
