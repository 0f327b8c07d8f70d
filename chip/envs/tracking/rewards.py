"""Stage-I tracking reward r^E (paper supplement, "Stage I Motion-Imitation Objective").

Pure functions of tensors. Reference quantities carry a ``ref_`` prefix (the paper's ``(·)*``). Shapes: N envs,
B = 14 tracking bodies (``chip.robot.g1.TRACKING_BODIES``, pelvis anchor first), M object slots, J = 29 joints,
L = 30 robot bodies.

    r^E = Δt (0.5 r_a^p + 0.5 r_a^R + r_B^p + r_B^R + r_B^v + r_B^ω + 0.5 r_O^p + 0.5 r_O^R
              - 0.1 P_Δu - 10 P_lim - 0.1 P_contact),   Δt = 4 × 0.005 s = 0.02 s.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from chip.utils.rotations import quat_angle, quat_apply, quat_conj, quat_mul, yaw_quat

# Term names in the order of the paper's table.
TERM_NAMES: tuple[str, ...] = (
    "anchor_pos",
    "anchor_rot",
    "body_pos",
    "body_rot",
    "body_lin_vel",
    "body_ang_vel",
    "object_pos",
    "object_rot",
    "action_rate",
    "joint_limit",
    "undesired_contacts",
)


@dataclass
class RewardConfig:
    """Weights and fixed RBF bandwidths σ of the supplement's reward table (defaults = the paper)."""

    w_anchor_pos: float = 0.5
    w_anchor_rot: float = 0.5
    w_body_pos: float = 1.0
    w_body_rot: float = 1.0
    w_body_lin_vel: float = 1.0
    w_body_ang_vel: float = 1.0
    w_object_pos: float = 0.5
    w_object_rot: float = 0.5
    w_action_rate: float = -0.1
    w_joint_limit: float = -10.0
    w_undesired_contacts: float = -0.1
    sigma_anchor_pos: float = 0.30  # m
    sigma_anchor_rot: float = 0.40  # rad
    sigma_body_pos: float = 0.30  # m
    sigma_body_rot: float = 0.40  # rad
    sigma_body_lin_vel: float = 1.00  # m/s
    sigma_body_ang_vel: float = 3.14  # rad/s
    sigma_object_pos: float = 0.30  # m
    sigma_object_rot: float = 0.40  # rad
    contact_threshold: float = 1.0  # N


@dataclass
class TrackingErrors:
    """Raw tracking errors of the tracked bodies (B, pelvis anchor first) and world object slots (M)."""

    anchor_pos: torch.Tensor  # (N,) ||p_a* - p_a||
    anchor_rot: torch.Tensor  # (N,) d_R(q_a*, q_a)
    body_pos: torch.Tensor  # (N, B) after the reference alignment
    body_rot: torch.Tensor  # (N, B) after the reference alignment
    body_lin_vel: torch.Tensor  # (N, B) global
    body_ang_vel: torch.Tensor  # (N, B) global
    object_pos: torch.Tensor  # (N, M) relative to the anchor
    object_rot: torch.Tensor  # (N, M)
    aligned_ref_pos: torch.Tensor  # (N, B, 3)

    def as_dict(self) -> dict[str, torch.Tensor]:
        """``{field: tensor}`` (the same tensors, not copies)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def nan_to_num(self) -> TrackingErrors:
        return TrackingErrors(**{k: torch.nan_to_num(v) for k, v in self.as_dict().items()})


def rbf(err: torch.Tensor, sigma: float) -> torch.Tensor:
    """K_σ(e) = exp(-(e/σ)²)."""
    return torch.exp(-torch.square(err / sigma))


def align_reference(
    anchor_pos: torch.Tensor,  # (N, 3) current pelvis
    anchor_quat: torch.Tensor,  # (N, 4)
    ref_anchor_pos: torch.Tensor,  # (N, 3)
    ref_anchor_quat: torch.Tensor,  # (N, 4)
    ref_body_pos: torch.Tensor,  # (N, B, 3)
    ref_body_quat: torch.Tensor,  # (N, B, 4)
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference bodies moved onto the current pelvis in planar position and yaw (reference height kept).

    q_Δ = Yaw(q_a ⊗ q_a*⁻¹),  p̄_a = [p_a^x, p_a^y, p_a*^z],
    p̃_b* = p̄_a + R(q_Δ)(p_b* - p_a*),  q̃_b* = q_Δ ⊗ q_b*.
    Returns (aligned positions (N, B, 3), aligned quaternions (N, B, 4)).
    """
    q_delta = yaw_quat(quat_mul(anchor_quat, quat_conj(ref_anchor_quat)))  # (N, 4)
    p_bar = torch.cat((anchor_pos[:, :2], ref_anchor_pos[:, 2:3]), dim=-1)  # (N, 3)
    q_delta_b = q_delta.unsqueeze(1).expand_as(ref_body_quat)  # (N, B, 4)
    pos = p_bar.unsqueeze(1) + quat_apply(q_delta_b, ref_body_pos - ref_anchor_pos.unsqueeze(1))
    quat = quat_mul(q_delta_b, ref_body_quat)
    return pos, quat


def body_position_errors(aligned_ref_pos: torch.Tensor, body_pos: torch.Tensor) -> torch.Tensor:
    """e_b^p = ||p̃_b* - p_b||₂ per tracked body (N, B)."""
    return torch.linalg.vector_norm(aligned_ref_pos - body_pos, dim=-1)


def object_relative_position_errors(
    anchor_pos: torch.Tensor,  # (N, 3)
    ref_anchor_pos: torch.Tensor,  # (N, 3)
    obj_pos: torch.Tensor,  # (N, M, 3)
    ref_obj_pos: torch.Tensor,  # (N, M, 3)
) -> torch.Tensor:
    """e_o^p = ||(p_o* - p_a*) - (p_o - p_a)||₂ per object slot (N, M)."""
    rel_ref = ref_obj_pos - ref_anchor_pos.unsqueeze(1)
    rel = obj_pos - anchor_pos.unsqueeze(1)
    return torch.linalg.vector_norm(rel_ref - rel, dim=-1)


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Σ_o m_o x_o / (Σ_o m_o + 1e-6) over the last axis (N,); zero when no slot is active."""
    m = mask.to(values.dtype)
    return (values * m).sum(-1) / (m.sum(-1) + 1e-6)


def action_rate_penalty(action: torch.Tensor, last_action: torch.Tensor) -> torch.Tensor:
    """P_Δu = ||u_t - u_{t-1}||₂² (N,)."""
    return torch.square(action - last_action).sum(-1)


def joint_limit_penalty(joint_pos: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """P_lim = Σ_j min([q_low - q]_+ + [q - q_high]_+, 1) (N,)."""
    violation = (low - joint_pos).clamp(min=0.0) + (joint_pos - high).clamp(min=0.0)
    return violation.clamp(max=1.0).sum(-1)


def undesired_contact_penalty(
    contact_force: torch.Tensor,  # (N, L) or (N, H, L): force norm per body [N] over the history H
    undesired: torch.Tensor,  # (L,) bool
    threshold: float = 1.0,
) -> torch.Tensor:
    """P_contact = Σ_{ℓ undesired} 𝟙[max_{τ∈H} ||F_ℓ,τ|| > threshold] (N,)."""
    force = contact_force if contact_force.dim() == 2 else contact_force.amax(dim=1)
    hit = (force > threshold) & undesired
    return hit.to(force.dtype).sum(-1)


def tracking_errors(
    body_pos: torch.Tensor,  # (N, B, 3) tracked bodies, world; body 0 = pelvis anchor
    body_quat: torch.Tensor,  # (N, B, 4)
    body_lin_vel: torch.Tensor,  # (N, B, 3)
    body_ang_vel: torch.Tensor,  # (N, B, 3)
    ref_body_pos: torch.Tensor,  # (N, B, 3)
    ref_body_quat: torch.Tensor,  # (N, B, 4)
    ref_body_lin_vel: torch.Tensor,  # (N, B, 3)
    ref_body_ang_vel: torch.Tensor,  # (N, B, 3)
    obj_pos: torch.Tensor,  # (N, M, 3)
    obj_quat: torch.Tensor,  # (N, M, 4)
    ref_obj_pos: torch.Tensor,  # (N, M, 3)
    ref_obj_quat: torch.Tensor,  # (N, M, 4)
) -> TrackingErrors:
    """The raw tracking errors (``TrackingErrors``): p, R after ``align_reference``, v, ω global, objects
    relative to the anchor."""
    anchor_pos, anchor_quat = body_pos[:, 0], body_quat[:, 0]
    ref_anchor_pos, ref_anchor_quat = ref_body_pos[:, 0], ref_body_quat[:, 0]
    aligned_pos, aligned_quat = align_reference(
        anchor_pos, anchor_quat, ref_anchor_pos, ref_anchor_quat, ref_body_pos, ref_body_quat
    )
    return TrackingErrors(
        anchor_pos=torch.linalg.vector_norm(ref_anchor_pos - anchor_pos, dim=-1),
        anchor_rot=quat_angle(ref_anchor_quat, anchor_quat),
        body_pos=body_position_errors(aligned_pos, body_pos),
        body_rot=quat_angle(aligned_quat, body_quat),
        body_lin_vel=torch.linalg.vector_norm(ref_body_lin_vel - body_lin_vel, dim=-1),
        body_ang_vel=torch.linalg.vector_norm(ref_body_ang_vel - body_ang_vel, dim=-1),
        object_pos=object_relative_position_errors(anchor_pos, ref_anchor_pos, obj_pos, ref_obj_pos),
        object_rot=quat_angle(ref_obj_quat, obj_quat),
        aligned_ref_pos=aligned_pos,
    )
