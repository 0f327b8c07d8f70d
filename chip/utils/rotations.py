"""Batched quaternion helpers (wxyz, Hamilton product, z-up); every function works on any leading shape."""

from __future__ import annotations

import torch


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` of wxyz quaternions (..., 4)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (= inverse for unit quaternions) of wxyz quaternions (..., 4)."""
    return torch.cat((q[..., :1], -q[..., 1:]), dim=-1)


def quat_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4): ``R(q) v``."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def quat_apply_inv(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors v (..., 3) by the inverse of unit quaternions q: ``R(q)^T v``."""
    return quat_apply(quat_conj(q), v)


def yaw_quat(q: torch.Tensor) -> torch.Tensor:
    """Heading (rotation about world z) part of wxyz quaternions (..., 4): ``Yaw(q)``.

    Uses the yaw angle of the rotated x axis, ``atan2(R10, R00)``, which is robust for any tilt below 90°.
    """
    w, x, y, z = q.unbind(-1)
    yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    half = 0.5 * yaw
    zeros = torch.zeros_like(half)
    return torch.stack((torch.cos(half), zeros, zeros, torch.sin(half)), dim=-1)


def quat_from_yaw(yaw: torch.Tensor) -> torch.Tensor:
    """wxyz quaternion (..., 4) of a rotation by ``yaw`` (...,) radians about world z."""
    zeros = torch.zeros_like(yaw)
    return torch.stack((torch.cos(0.5 * yaw), zeros, zeros, torch.sin(0.5 * yaw)), dim=-1)


def quat_angle(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Geodesic angle d_R(q1, q2) = 2 arccos(clip(|q1ᵀq2|, 0, 1)) in [0, π] (...,).

    Evaluated as ``2 atan2(|vec(q1⁻¹q2)|, |w(q1⁻¹q2)|)``, the same quantity without arccos' loss of precision
    near zero error.
    """
    d = quat_mul(quat_conj(q1), q2)
    return 2.0 * torch.atan2(torch.linalg.vector_norm(d[..., 1:], dim=-1), d[..., 0].abs())


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) of unit wxyz quaternions (..., 4)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def quat_to_rot6(q: torch.Tensor) -> torch.Tensor:
    """Continuous 6-D rotation features (..., 6): the first two columns of R(q), column-major."""
    m = quat_to_matrix(q)
    return torch.cat((m[..., :, 0], m[..., :, 1]), dim=-1)
