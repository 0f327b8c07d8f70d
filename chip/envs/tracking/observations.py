"""Stage-I observation groups o^E (pure functions of tensors).

Frames: "heading frame" = the current pelvis position rotated by the current pelvis yaw only, so the policy sees
the reference relative to the current humanoid state, independent of the world heading. Orientations are 6-D
(first two rotation-matrix columns). Shapes: N envs, B = 14 tracked bodies, K = object slots in the
observation (fixed per config so every expert shares one o^E layout), J = 29 joints, L = 30 robot bodies.

Groups (dims for B = 14, J = 29, K = 1, L = 30); ``proprio`` and ``reference`` are configured as their
parts (``chip.envs.common_terms.PROPRIO_PARTS``, ``chip.envs.tracking.terms.REFERENCE_PARTS``;
docs/observations.md):
    proprio    (N, 96)  gravity in base (3), base lin vel in base (3), base ang vel in base (3),
                        joint pos − default (J), joint vel (J), last action (J)
    reference  (N, 239) next reference frame: body pos (B·3), body rot6 (B·6), body lin vel (B·3), body ang vel
                        (B·3) in the heading frame, reference joint pos − default (J)
    object     (N, 22K) per slot: next reference object pos, rot6, lin vel; current object pos, rot6 (all
                        heading frame); reference activity m_o — all zeros for slots without an object
    privileged (N, 373+6K) critic only: tracked bodies' pos/rot6/lin vel/ang vel (heading frame), aligned body
                        position error vectors, contact-force features log1p(F) per body and kind (L·4),
                        pelvis height, current object lin/ang vel
"""

from __future__ import annotations

import torch

from chip.utils.rotations import quat_apply_inv, quat_conj, quat_mul, quat_to_rot6, yaw_quat

GRAVITY_W = (0.0, 0.0, -1.0)


def points_in_heading(anchor_pos: torch.Tensor, q_heading: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """R(q_h)ᵀ (p - p_a) for points (N, K, 3) → (N, K·3)."""
    q = q_heading.unsqueeze(1).expand(points.shape[:-1] + (4,))
    return quat_apply_inv(q, points - anchor_pos.unsqueeze(1)).flatten(1)


def vectors_in_heading(q_heading: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
    """R(q_h)ᵀ v for free vectors (N, K, 3) → (N, K·3)."""
    q = q_heading.unsqueeze(1).expand(vectors.shape[:-1] + (4,))
    return quat_apply_inv(q, vectors).flatten(1)


def rot6_in_heading(q_heading: torch.Tensor, quats: torch.Tensor) -> torch.Tensor:
    """6-D rotation of q_h⁻¹ ⊗ q for quaternions (N, K, 4) → (N, K·6)."""
    q = quat_conj(q_heading).unsqueeze(1).expand_as(quats)
    return quat_to_rot6(quat_mul(q, quats)).flatten(1)


def projected_gravity(root_quat: torch.Tensor) -> torch.Tensor:
    """R(q)ᵀ g (N, 3) of the base quaternions (N, 4), g = (0, 0, -1)."""
    g = torch.zeros(root_quat.shape[:-1] + (3,), dtype=root_quat.dtype, device=root_quat.device)
    g[..., 2] = GRAVITY_W[2]
    return quat_apply_inv(root_quat, g)


def in_base_frame(root_quat: torch.Tensor, v_w: torch.Tensor) -> torch.Tensor:
    """R(q)ᵀ v (N, 3) of world vectors (N, 3)."""
    return quat_apply_inv(root_quat, v_w)


def proprio_obs(
    root_quat: torch.Tensor,  # (N, 4)
    root_lin_vel_w: torch.Tensor,  # (N, 3)
    root_ang_vel_w: torch.Tensor,  # (N, 3)
    joint_pos: torch.Tensor,  # (N, J)
    joint_vel: torch.Tensor,  # (N, J)
    default_joint_pos: torch.Tensor,  # (J,)
    last_action: torch.Tensor,  # (N, J)
) -> torch.Tensor:
    """s^prop = [R(q)ᵀ g, R(q)ᵀ v, R(q)ᵀ ω, q - q_default, q̇, u_{t-1}] (N, 9 + 3J)."""
    return torch.cat(
        (
            projected_gravity(root_quat),
            in_base_frame(root_quat, root_lin_vel_w),
            in_base_frame(root_quat, root_ang_vel_w),
            joint_pos - default_joint_pos,
            joint_vel,
            last_action,
        ),
        dim=-1,
    )


def reference_obs(
    anchor_pos: torch.Tensor,  # (N, 3) current pelvis
    anchor_quat: torch.Tensor,  # (N, 4)
    ref_body_pos: torch.Tensor,  # (N, B, 3) next reference frame, world
    ref_body_quat: torch.Tensor,  # (N, B, 4)
    ref_body_lin_vel: torch.Tensor,  # (N, B, 3)
    ref_body_ang_vel: torch.Tensor,  # (N, B, 3)
    ref_joint_pos: torch.Tensor,  # (N, J)
    default_joint_pos: torch.Tensor,  # (J,)
) -> torch.Tensor:
    """Next reference frame relative to the current pelvis heading frame (N, 15B + J)."""
    qh = yaw_quat(anchor_quat)
    return torch.cat(
        (
            points_in_heading(anchor_pos, qh, ref_body_pos),
            rot6_in_heading(qh, ref_body_quat),
            vectors_in_heading(qh, ref_body_lin_vel),
            vectors_in_heading(qh, ref_body_ang_vel),
            ref_joint_pos - default_joint_pos,
        ),
        dim=-1,
    )


def object_obs(
    anchor_pos: torch.Tensor,  # (N, 3)
    anchor_quat: torch.Tensor,  # (N, 4)
    ref_obj_pos: torch.Tensor,  # (N, K, 3) next reference object frame
    ref_obj_quat: torch.Tensor,  # (N, K, 4)
    ref_obj_lin_vel: torch.Tensor,  # (N, K, 3)
    obj_pos: torch.Tensor,  # (N, K, 3) current object state
    obj_quat: torch.Tensor,  # (N, K, 4)
    ref_obj_active: torch.Tensor,  # (N, K) bool: m_{o,t+1}
    present: torch.Tensor,  # (N, K) bool: the episode's clip has an object in this slot
) -> torch.Tensor:
    """Per slot [ref pos, ref rot6, ref lin vel, pos, rot6, m] in the heading frame, zeroed if absent (N, 22K)."""
    n, k = present.shape
    qh = yaw_quat(anchor_quat)
    feats = torch.cat(
        (
            points_in_heading(anchor_pos, qh, ref_obj_pos).view(n, k, 3),
            rot6_in_heading(qh, ref_obj_quat).view(n, k, 6),
            vectors_in_heading(qh, ref_obj_lin_vel).view(n, k, 3),
            points_in_heading(anchor_pos, qh, obj_pos).view(n, k, 3),
            rot6_in_heading(qh, obj_quat).view(n, k, 6),
            ref_obj_active.to(anchor_pos.dtype).unsqueeze(-1),
        ),
        dim=-1,
    )  # (N, K, 22)
    return (feats * present.to(feats.dtype).unsqueeze(-1)).flatten(1)


def privileged_obs(
    body_pos: torch.Tensor,  # (N, B, 3) tracked bodies, world; body 0 = pelvis
    body_quat: torch.Tensor,  # (N, B, 4)
    body_lin_vel: torch.Tensor,  # (N, B, 3)
    body_ang_vel: torch.Tensor,  # (N, B, 3)
    aligned_ref_pos: torch.Tensor,  # (N, B, 3) current-frame reference after alignment
    contact_force: torch.Tensor,  # (N, L, 4) force norms [floor, scene, object, self]
    obj_lin_vel: torch.Tensor,  # (N, K, 3)
    obj_ang_vel: torch.Tensor,  # (N, K, 3)
    present: torch.Tensor,  # (N, K) bool
) -> torch.Tensor:
    """Critic-only state (N, 15B + 3B + 4L + 1 + 6K); see the module docstring."""
    anchor_pos, qh = body_pos[:, 0], yaw_quat(body_quat[:, 0])
    m = present.to(body_pos.dtype).unsqueeze(-1)
    return torch.cat(
        (
            points_in_heading(anchor_pos, qh, body_pos),
            rot6_in_heading(qh, body_quat),
            vectors_in_heading(qh, body_lin_vel),
            vectors_in_heading(qh, body_ang_vel),
            vectors_in_heading(qh, aligned_ref_pos - body_pos),
            torch.log1p(contact_force.clamp(min=0.0)).flatten(1),
            anchor_pos[:, 2:3],
            vectors_in_heading(qh, obj_lin_vel * m),
            vectors_in_heading(qh, obj_ang_vel * m),
        ),
        dim=-1,
    )
