"""The Stage-III critic's privileged state (pure function). Shapes: N envs, L = 30 bodies, J = 29 joints."""

from __future__ import annotations

import torch

from chip.robot import g1
from chip.utils.rotations import quat_apply_inv, quat_conj, quat_mul, yaw_quat

L, J = len(g1.BODY_NAMES), g1.NUM_JOINTS
PRIVILEGED_DIM = 1 + 3 + 6 + 2 * J + 3 * L + L + 10 + 2  # 200


def privileged_obs(
    root_pos: torch.Tensor,  # (N, 3)
    root_quat: torch.Tensor,  # (N, 4)
    root_lin_vel: torch.Tensor,  # (N, 3) world
    root_ang_vel: torch.Tensor,  # (N, 3) world
    joint_pos: torch.Tensor,  # (N, J) minus the default pose
    joint_vel: torch.Tensor,  # (N, J)
    body_pos: torch.Tensor,  # (N, L, 3) world
    scene_force: torch.Tensor,  # (N, L) contact force against furniture [N]
    obj_pos: torch.Tensor,  # (N, 3) world (zeros without an object)
    obj_quat: torch.Tensor,  # (N, 4)
    obj_lin_vel: torch.Tensor,  # (N, 3) world
    has_object: torch.Tensor,  # (N,) bool
    phase: torch.Tensor,  # (N,) long
) -> torch.Tensor:
    """[h, R(q)ᵀg, R(q)ᵀv, R(q)ᵀω, q − q₀, q̇, bodies − root (heading), log(1 + F_scene), object rel. pos (heading),
    object quat (heading), object vel (heading), has object, phase] (N, 200)."""
    n = root_pos.shape[0]
    yaw = yaw_quat(root_quat)
    g = torch.zeros_like(root_lin_vel)
    g[:, 2] = -1.0
    rel_bodies = quat_apply_inv(yaw[:, None].expand(-1, body_pos.shape[1], -1), body_pos - root_pos[:, None])
    m = has_object[:, None].float()
    return torch.cat(
        (
            root_pos[:, 2:3],
            quat_apply_inv(root_quat, g),
            quat_apply_inv(root_quat, root_lin_vel),
            quat_apply_inv(root_quat, root_ang_vel),
            joint_pos,
            joint_vel,
            rel_bodies.reshape(n, -1),
            torch.log1p(scene_force.clamp(min=0)),
            m * quat_apply_inv(yaw, obj_pos - root_pos),
            m * quat_mul(quat_conj(yaw), obj_quat),
            m * quat_apply_inv(yaw, obj_lin_vel),
            m,
            phase[:, None].float(),
        ),
        -1,
    )
