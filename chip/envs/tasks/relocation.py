"""Object relocation (paper supp., "Downstream Tasks"): move the env's object to a 3-D target and keep it there."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from chip.envs.tasks.command import RELOC, EpisodeEnd, Placement, TaskCommand
from chip.envs.tasks.config import base_terminations, relocation_rewards, shared_penalties
from chip.envs.tasks.registry import TaskConfig, register_task
from chip.envs.term_config import TermConfig


def relocation_terminations() -> dict[str, TermConfig]:
    """Fall, failed worlds, and success: the object held within ``success_radius`` for ``hold_s``."""
    return {**base_terminations(), "reloc_done": TermConfig("chip.envs.tasks.terms:reloc_done")}


@dataclass
class RelocationConfig(TaskConfig):
    episode_length_s: float = 15.0  # choice
    hold_s: float = 2.5  # success: d_3D < success_radius for this long
    reloc_distance: list[float] = field(default_factory=lambda: [1.0, 2.0])  # object target from its start [m]
    reloc_start_gap: list[float] = field(default_factory=lambda: [0.3, 0.8])  # start beyond reach [m] (choice)
    reach_margin: float = 0.45  # the navigation radius around the object (unused without a navigation phase)
    rewards: dict = field(default_factory=lambda: {**relocation_rewards(), **shared_penalties()})
    terminations: dict = field(default_factory=relocation_terminations)
    table_column: str = "Object Reloc."
    report_collisions: bool = False


def relocation_outcome(ep: EpisodeEnd) -> tuple[torch.Tensor, torch.Tensor]:
    """Success: final object → target xy distance < ``success_radius`` and no fall; Dist: that distance."""
    return (ep.d_obj_xy < ep.radius) & ~ep.fell, ep.d_obj_xy


@register_task("relocation", RelocationConfig)
class RelocationCommand(TaskCommand):
    uses_objects = True
    start_phase = RELOC

    def place(self, env_ids, points, admissible, clearance, generator) -> Placement:
        c = self.task_cfg
        lo, hi = c.reloc_start_gap
        return self.place_object(
            points, admissible, clearance, generator, c.reloc_distance, lambda r: (r + lo, r + hi), c.reach_margin
        )

    def outcome(self, ep: EpisodeEnd) -> tuple[torch.Tensor, torch.Tensor]:
        return relocation_outcome(ep)
