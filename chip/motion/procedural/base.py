"""Planar base (pelvis heading-frame) trajectories: velocity commands, turns, and path following.

A base trajectory is ``xy (T, 2)`` and ``yaw (T,)`` sampled at ``fps``; the footstep planner puts the feet
under it and the IK puts the pelvis on it.
"""

from __future__ import annotations

import numpy as np


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(a)))


def smoothstep(s: np.ndarray) -> np.ndarray:
    """C1 ease 0 -> 1 on s in [0, 1] (clipped)."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3 - 2 * s)


def moving_average(x: np.ndarray, width: int) -> np.ndarray:
    """Edge-padded centred moving average along axis 0 (width frames)."""
    if width <= 1:
        return x
    pad = width // 2
    xp = np.concatenate([np.repeat(x[:1], pad, 0), x, np.repeat(x[-1:], width - 1 - pad, 0)])
    kernel = np.ones(width) / width
    if x.ndim == 1:
        return np.convolve(xp, kernel, mode="valid")
    return np.stack([np.convolve(xp[:, j], kernel, mode="valid") for j in range(x.shape[1])], 1)


def integrate_commands(
    cmds: list[tuple[float, float, float, float]],
    fps: float,
    x0=(0.0, 0.0),
    yaw0: float = 0.0,
    blend: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Base xy (T, 2), yaw (T,) from (duration s, vx, vy, wz) commands in the heading frame.

    Velocities are blended over ``blend`` seconds, so starts and stops are smooth.
    """
    vel = np.concatenate([np.tile(np.array(c[1:], float), (max(1, round(c[0] * fps)), 1)) for c in cmds])
    vel = moving_average(moving_average(vel, int(blend * fps)), int(blend * fps))  # (T, 3)
    yaw = yaw0 + np.concatenate([[0.0], np.cumsum(vel[:-1, 2]) / fps])
    c, s = np.cos(yaw), np.sin(yaw)
    world_v = np.stack([c * vel[:, 0] - s * vel[:, 1], s * vel[:, 0] + c * vel[:, 1]], -1)
    xy = np.asarray(x0, float) + np.concatenate([np.zeros((1, 2)), np.cumsum(world_v[:-1], 0) / fps])
    return xy, yaw


def turn_in_place(xy, yaw_from: float, yaw_to: float, fps: float, rate: float = 1.0):
    """Rotate on the spot: xy (T, 2), yaw (T,) with a smooth profile at ~``rate`` rad/s peak-average."""
    delta = float(wrap(yaw_to - yaw_from))
    n = max(2, round((abs(delta) / rate + 0.2) * fps))
    yaw = yaw_from + delta * smoothstep(np.linspace(0, 1, n))
    return np.tile(np.asarray(xy, float), (n, 1)), yaw


def stand(xy, yaw: float, duration: float, fps: float):
    """Hold still: xy (T, 2), yaw (T,)."""
    n = max(1, round(duration * fps))
    return np.tile(np.asarray(xy, float), (n, 1)), np.full(n, float(yaw))


def resample_polyline(points: np.ndarray, step: float) -> np.ndarray:
    """Points (M, 2) -> evenly spaced points (K, 2) ``step`` apart along the polyline."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return points[:1]
    q = np.linspace(0, s[-1], max(2, int(np.ceil(s[-1] / step)) + 1))
    return np.stack([np.interp(q, s, points[:, 0]), np.interp(q, s, points[:, 1])], -1)


def speed_profile(length: float, v_max: np.ndarray | float, fps: float, accel: float = 0.6) -> np.ndarray:
    """Arc length per frame (T,) for travelling ``length`` m with a trapezoidal speed (start/stop at rest).

    ``v_max`` may be a function of arc length, sampled as an array on a uniform grid over [0, length].
    """
    vmax = np.atleast_1d(np.asarray(v_max, float))
    grid = np.linspace(0.0, length, len(vmax)) if len(vmax) > 1 else None
    s, v, out, dt = 0.0, 0.0, [0.0], 1.0 / fps
    while s < length - 1e-4 and len(out) < 100000:
        cap = float(np.interp(s, grid, vmax)) if grid is not None else float(vmax[0])
        v_stop = np.sqrt(max(2 * accel * (length - s), 0.0))
        v = min(v + accel * dt, cap, max(v_stop, 0.05))
        s = min(s + v * dt, length)
        out.append(s)
    return np.array(out)


def follow_path(
    points: np.ndarray,
    fps: float,
    speed: float,
    heading_offset: np.ndarray | float | None = None,
    slow_speed: float = 0.3,
    accel: float = 0.6,
) -> tuple[np.ndarray, np.ndarray]:
    """Walk along a polyline (M, 2): base xy (T, 2), yaw (T,) = path tangent + offset.

    ``heading_offset`` (K,) on the 1 cm resampled path (0 = facing forward, +-pi/2 = sideways, pi =
    backwards); the speed drops to ``slow_speed`` where the offset is not 0 or pi.
    """
    path = resample_polyline(np.asarray(points, float), 0.01)  # (K, 2)
    k = len(path)
    offset = np.zeros(k) if heading_offset is None else np.asarray(heading_offset, float)
    if offset.ndim == 0:
        offset = np.full(k, float(offset))
    if len(offset) != k:
        raise ValueError(f"follow_path: heading_offset has {len(offset)} values, expected {k} (1 cm resampling)")
    tangent = np.diff(path, axis=0, append=path[-1:] + (path[-1:] - path[-2:-1]))
    tang_yaw = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    tang_yaw = moving_average(tang_yaw, 31)
    side = np.abs(np.sin(offset))  # 1 when sideways
    vmax = speed * (1 - side) + min(slow_speed, speed) * side
    s = speed_profile((k - 1) * 0.01, vmax, fps, accel)  # (T,)
    idx = s / 0.01
    xy = np.stack([np.interp(idx, np.arange(k), path[:, j]) for j in range(2)], -1)
    yaw = np.interp(idx, np.arange(k), tang_yaw + offset)
    return xy, yaw


def concat(*segments: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Join (xy, yaw) segments, dropping each segment's first frame when it repeats the previous last one."""
    xs, ys = [segments[0][0]], [np.asarray(segments[0][1], float)]
    for xy, yaw in segments[1:]:
        yaw = np.asarray(yaw, float)
        yaw = yaw + (ys[-1][-1] - yaw[0]) + wrap(yaw[0] - ys[-1][-1])  # continuous yaw
        if np.allclose(xy[0], xs[-1][-1]) and abs(yaw[0] - ys[-1][-1]) < 1e-9:
            xy, yaw = xy[1:], yaw[1:]
        xs.append(xy)
        ys.append(yaw)
    return np.concatenate(xs), np.concatenate(ys)


def base_speed(xy: np.ndarray, yaw: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Planar speed (T,) [m/s] and yaw rate (T,) [rad/s] by central differences."""
    v = np.linalg.norm(np.gradient(xy, axis=0), axis=1) * fps
    w = np.gradient(np.unwrap(yaw)) * fps
    return v, w
