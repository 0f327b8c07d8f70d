"""Resampling of clips to the control rate (50 Hz): linear for positions and joints, slerp for quaternions."""

from __future__ import annotations

import numpy as np

from chip.motion.clip import MotionClip
from chip.utils.rotations_np import quat_continuous, quat_slerp

TARGET_FPS = 50.0
FPS_TOL = 1e-6  # a source within this of the target keeps its frames


def sample_points(num_frames: int, src_fps: float, dst_fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source frames (i0, i1) and weights alpha (K,) for output frames k / dst_fps covering the clip.

    The output spans ``[0, (T - 1) / src_fps]``: K = floor(duration * dst_fps) + 1 frames, the last one at or
    before the source's last frame.
    """
    if src_fps <= 0 or dst_fps <= 0:
        raise ValueError(f"fps must be > 0, got src {src_fps}, dst {dst_fps}")
    duration = (num_frames - 1) / src_fps
    k = int(np.floor(duration * dst_fps + 1e-9)) + 1
    u = np.arange(k) * (src_fps / dst_fps)  # (K,) fractional source frame
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.int64), num_frames - 1)
    i1 = np.minimum(i0 + 1, num_frames - 1)
    alpha = np.clip(u - i0, 0.0, 1.0)
    return i0, i1, alpha


def lerp_frames(x: np.ndarray, i0: np.ndarray, i1: np.ndarray, alpha: np.ndarray, axis: int = 0) -> np.ndarray:
    """Linear interpolation of ``x`` along ``axis`` (the frame axis) at fractional frames."""
    x = np.moveaxis(np.asarray(x, dtype=np.float64), axis, 0)
    a = alpha.reshape((-1,) + (1,) * (x.ndim - 1))
    return np.moveaxis((1.0 - a) * x[i0] + a * x[i1], 0, axis)


def slerp_frames(q: np.ndarray, i0: np.ndarray, i1: np.ndarray, alpha: np.ndarray, axis: int = 0) -> np.ndarray:
    """Slerp of unit quaternions ``q`` (..., 4) along the frame ``axis`` at fractional frames."""
    q = np.moveaxis(np.asarray(q, dtype=np.float64), axis, 0)
    a = np.broadcast_to(alpha.reshape((-1,) + (1,) * (q.ndim - 2)), (len(alpha),) + q.shape[1:-1])
    return np.moveaxis(quat_continuous(quat_slerp(q[i0], q[i1], a)), 0, axis)


def resample_clip(clip: MotionClip, fps: float = TARGET_FPS) -> MotionClip:
    """``clip`` at ``fps``; returned unchanged when it already is within ``FPS_TOL`` of it."""
    if abs(clip.fps - fps) <= FPS_TOL:
        return clip
    i0, i1, alpha = sample_points(clip.num_frames, clip.fps, fps)
    nearest = np.where(alpha < 0.5, i0, i1)
    return clip.replace(
        fps=fps,
        root_pos=lerp_frames(clip.root_pos, i0, i1, alpha),
        root_quat=slerp_frames(clip.root_quat, i0, i1, alpha),
        joint_pos=lerp_frames(clip.joint_pos, i0, i1, alpha),
        object_pos=lerp_frames(clip.object_pos, i0, i1, alpha, axis=1),
        object_quat=slerp_frames(clip.object_quat, i0, i1, alpha, axis=1),
        object_active=clip.object_active[:, nearest],
    )
