"""Stage-III task rewards (paper supp., "Downstream Tasks"): pure functions of explicit tensors.

Shapes: N envs, L = 30 robot bodies, K furniture boxes, J = 29 joints. Each raw term is multiplied by its
weight and Δt = 0.02 s by the env core (``chip.envs.terms.weighted_sum``); the phase gate of the compositional
task (navigation terms only in phase 0, relocation terms only in phase 1) is applied by the term adapters.
"""

from __future__ import annotations

import torch


def nav_position(d: torch.Tensor, d_th: torch.Tensor | float, scale: float = 0.5) -> torch.Tensor:
    """r_pos = exp(−max(d − d_th, 0) / 0.5) (N,) of the planar base–target distance d (N,)."""
    return torch.exp(-(d - d_th).clamp(min=0.0) / scale)


def improvement(d_prev: torch.Tensor, d: torch.Tensor, inside: torch.Tensor | None = None) -> torch.Tensor:
    """r_improve = clip(d_{t−1} − d_t, −1, 1) (N,); zero where ``inside`` (N,) bool (target region)."""
    r = (d_prev - d).clamp(-1.0, 1.0)
    return r if inside is None else torch.where(inside, 0.0, r)


def stillness(
    d: torch.Tensor,
    d_th: torch.Tensor | float,
    v_xy: torch.Tensor,
    q: torch.Tensor,
    q_default: torch.Tensor,
    sigma_v: float,
    sigma_q: float,
) -> torch.Tensor:
    """r_still = I[d < d_th] exp(−‖v_xy‖/σ_v) exp(−‖q − q_default‖²/σ_q) (N,); v_xy (N, 2), q (N, J)."""
    still = torch.exp(-v_xy.norm(dim=-1) / sigma_v) * torch.exp(-(q - q_default).square().sum(-1) / sigma_q)
    return torch.where(d < d_th, still, 0.0)


def points_in_boxes(
    points: torch.Tensor,
    box_pos: torch.Tensor,
    box_half: torch.Tensor,
    box_yaw: torch.Tensor,
    valid: torch.Tensor,
    margin: float = 0.0,
) -> torch.Tensor:
    """(N, L) bool: point l (N, L, 3) lies inside one of the valid (N, K) yaw-rotated boxes (N, K, 3) grown by
    margin."""
    d = points[:, :, None] - box_pos[:, None]  # (N, L, K, 3)
    c, s = torch.cos(box_yaw)[:, None], torch.sin(box_yaw)[:, None]  # (N, 1, K)
    local = torch.stack((c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]), -1)
    inside = (local.abs() <= box_half[:, None] + margin).all(-1) & valid[:, None]  # (N, L, K)
    return inside.any(-1)


def scene_collision(
    scene_force: torch.Tensor, undesired: torch.Tensor, intersect: torch.Tensor, threshold: float = 1.0
) -> torch.Tensor:
    """1 where a non-allowed body (undesired (L,) bool) pushes the scene with > threshold N (scene_force (N, L))
    or any body intersects the furniture geometrically (intersect (N, L) bool), else 0 (N,)."""
    contact = ((scene_force > threshold) & undesired).any(-1)
    return (contact | intersect.any(-1)).float()


def excessive_velocity(root_lin_vel: torch.Tensor, threshold: float) -> torch.Tensor:
    """1 where the root speed ‖v‖ (N, 3) exceeds ``threshold`` m/s, else 0 (N,)."""
    return (root_lin_vel.norm(dim=-1) > threshold).float()


def energy(torque: torch.Tensor, joint_vel: torch.Tensor) -> torch.Tensor:
    """Mechanical power Σ_j |τ_j q̇_j| (N,) of torques and joint velocities (N, J)."""
    return (torque * joint_vel).abs().sum(-1)


def pd_torque(
    target: torch.Tensor, q: torch.Tensor, qd: torch.Tensor, kp: torch.Tensor, kd: torch.Tensor, limit: torch.Tensor
) -> torch.Tensor:
    """Position-servo torque clip(k_p (q* − q) − k_d q̇, ±τ_max) (N, J); gains and limits (J,)."""
    return torch.maximum(torch.minimum(kp * (target - q) - kd * qd, limit), -limit)


def object_target(d3: torch.Tensor, scale: float = 0.5) -> torch.Tensor:
    """r_target = exp(−d_3D / 0.5) (N,) of the 3-D object–target distance (N,)."""
    return torch.exp(-d3 / scale)
