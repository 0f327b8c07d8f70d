"""Batched quaternion helpers in numpy (wxyz, Hamilton product, active rotations): the mirror of
``chip.utils.rotations`` (torch) under the same names, plus what only the offline motion tools need."""

from __future__ import annotations

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of (..., 4) wxyz quaternions (broadcasting)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions) of (..., 4)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_apply(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) for rotations by ``angle (...)`` about unit ``axis (..., 3)``."""
    half = 0.5 * np.asarray(angle)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) = axis * angle (angle in [0, pi]) of unit quaternions (..., 4)."""
    q = np.where(q[..., :1] < 0, -q, q)  # shortest rotation
    s = np.linalg.norm(q[..., 1:], axis=-1)  # (...) = sin(angle/2)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    # angle / sin(angle/2) -> 2 as s -> 0 (Taylor: 2 + angle^2/12)
    scale = np.where(s > 1e-8, angle / np.maximum(s, 1e-12), 2.0 + angle**2 / 12.0)
    return q[..., 1:] * scale[..., None]


def quat_slerp(q0: np.ndarray, q1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Spherical interpolation from ``q0`` to ``q1`` (..., 4) at ``alpha (...)`` along the shorter arc."""
    alpha = np.asarray(alpha, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    small = sin_t < 1e-6
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - alpha, np.sin((1.0 - alpha) * theta) / safe)
    w1 = np.where(small, alpha, np.sin(alpha * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def quat_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` so consecutive quaternions lie in the same hemisphere (same rotations)."""
    q = np.moveaxis(np.array(q, dtype=np.float64), axis, 0)
    if q.shape[0] > 1:
        flips = np.sum(q[1:] * q[:-1], axis=-1) < 0  # (T-1, ...)
        sign = np.concatenate([np.ones_like(flips[:1], dtype=np.float64), 1.0 - 2.0 * (np.cumsum(flips, 0) % 2)])
        q = q * sign[..., None]
    return np.moveaxis(q, 0, axis)


def quat_from_yaw_pitch(yaw: np.ndarray, pitch: np.ndarray | float = 0.0) -> np.ndarray:
    """(..., 4) wxyz for a yaw (about z) followed by a pitch (about the new y)."""
    yaw = np.asarray(yaw, float)
    pitch = np.broadcast_to(np.asarray(pitch, float), yaw.shape)
    cy, sy, cp, sp = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    return np.stack([cy * cp, -sy * sp, cy * sp, sy * cp], -1)
