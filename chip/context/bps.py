"""Object Basis Point Set: fixed points β_m in the unit ball, moved by the root pose (full rotation), and per
point the distance to the active object's surface, capped (paper supp., "BPS"):

    B_m = min(min_k ‖p_root + R(q_root) β_m − s_k‖, cap)

The points are a seeded buffer, so they travel in the model's ``state_dict``.
"""

from __future__ import annotations

import torch
from torch import nn

from chip.context.shapes import ObjectShapes, from_frame, nearest, to_frame


def unit_ball_points(n: int, seed: int) -> torch.Tensor:
    """n points (n, 3) uniform in the unit ball, deterministic by seed."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, 3, generator=g)
    return d / d.norm(dim=-1, keepdim=True) * torch.rand(n, 1, generator=g) ** (1.0 / 3.0)


class BPS(nn.Module):
    """BPS features (B, n_points) of an object given by world surface samples or by analytic primitives."""

    def __init__(self, n_points: int = 512, seed: int = 0, cap: float = 10.0, radius: float = 1.0):
        super().__init__()
        self.cap = cap
        self.register_buffer("points", radius * unit_ball_points(n_points, seed))  # (P, 3)

    def basis(self, root_pos: torch.Tensor, root_quat: torch.Tensor) -> torch.Tensor:
        """World basis points (B, P, 3) for root poses (B, 3), (B, 4)."""
        return from_frame(root_pos, root_quat, self.points.expand(root_pos.shape[0], -1, -1))

    def from_samples(self, root_pos: torch.Tensor, root_quat: torch.Tensor, samples: torch.Tensor) -> torch.Tensor:
        """Distances (B, P) to the nearest of the world surface samples (B, S, 3), capped."""
        return nearest(self.basis(root_pos, root_quat), samples)[0].clamp(max=self.cap)

    def from_shapes(
        self,
        root_pos: torch.Tensor,  # (B, 3)
        root_quat: torch.Tensor,  # (B, 4)
        shapes: ObjectShapes,
        active: torch.Tensor,  # (B,) long: each env's active object (-1: none → all points at the cap)
        obj_pos: torch.Tensor,  # (B, 3)
        obj_quat: torch.Tensor,  # (B, 4)
    ) -> torch.Tensor:
        """Exact distances (B, P) to the active object's primitive surfaces, capped."""
        local = to_frame(obj_pos, obj_quat, self.basis(root_pos, root_quat))  # (B, P, 3) object frame
        d = shapes.surface_distance(active.clamp(min=0), local).clamp(max=self.cap)
        return torch.where((active < 0).unsqueeze(-1), torch.full_like(d, self.cap), d)
