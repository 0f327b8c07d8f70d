"""Footstep planner: alternate steps that keep the feet under a planar base trajectory, with swing arcs.

Each foot lands where its nominal place under the base (``FOOT_OFFSET`` in the heading frame) will be at
the middle of its coming stance, so the pelvis passes over it. When both feet are within ``tol`` of their
nominal places the robot stands (no step). Stance feet do not move; swing feet stay in place until they are
``LIFT_DELAY`` into the swing (clear of the floor), then travel on a smoothstep while rising on a sine arc.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chip.motion.procedural.base import smoothstep, wrap

FOOT_OFFSET = np.array([0.039, 0.119])  # foot site in the heading frame at the stand pose (x fwd, y left)
FOOT_Z = -0.001  # foot-site height when the sole is on the floor (stand pose)
LIFT_DELAY = 0.12  # fraction of the swing before the foot moves horizontally (and after it stops)
MIN_WIDTH = 0.17  # minimum lateral distance between the feet in the stance foot's frame [m]


@dataclass
class FootPlan:
    pos: np.ndarray  # (T, 2, 3) foot-site targets, [left, right]
    yaw: np.ndarray  # (T, 2)
    contact: np.ndarray  # (T, 2) bool
    steps: list  # (foot, t_lift, t_land) per step


def step_time(speed: float) -> float:
    """Seconds per step (swing + double support) for a base speed [m/s]."""
    return float(np.clip(0.6 - 0.22 * speed, 0.28, 0.6))


def nominal(xy: np.ndarray, yaw: np.ndarray, i: int, side: int) -> tuple[np.ndarray, float]:
    """Nominal foot xy (2,) and yaw for frame i; side +1 left, -1 right."""
    c, s = np.cos(yaw[i]), np.sin(yaw[i])
    off = np.array([FOOT_OFFSET[0], side * FOOT_OFFSET[1]])
    return xy[i] + np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]]), float(yaw[i])


def _keep_apart(target: np.ndarray, t_yaw: float, other: np.ndarray, side: int) -> np.ndarray:
    """Push a landing spot out so it stays ``MIN_WIDTH`` on its own side of the other (stance) foot."""
    c, s = np.cos(t_yaw), np.sin(t_yaw)
    d = target - other
    lat = -s * d[0] + c * d[1]
    if side * lat < MIN_WIDTH:
        target = target + (side * MIN_WIDTH - lat) * np.array([-s, c])
    return target


def plan_footsteps(
    xy: np.ndarray, yaw: np.ndarray, fps: float, tol: float = 0.03, swing_height: float = 0.07
) -> FootPlan:
    """Footsteps and per-frame foot targets for a base trajectory xy (T, 2), yaw (T,)."""
    t_len = len(xy)
    speed = np.linalg.norm(np.gradient(xy, axis=0), axis=1) * fps  # (T,)
    feet = [nominal(xy, yaw, 0, 1), nominal(xy, yaw, 0, -1)]
    pos = np.zeros((t_len, 2, 3))
    fyaw = np.zeros((t_len, 2))
    contact = np.ones((t_len, 2), dtype=bool)
    pos[..., 2] = FOOT_Z
    steps, t, next_foot = [], 0, None
    sides = (1, -1)

    def error(k: int, target) -> float:
        return float(np.linalg.norm(feet[k][0] - target[0]) + 0.15 * abs(wrap(feet[k][1] - target[1])))

    while t < t_len:
        ts = step_time(float(speed[min(t + int(0.3 * fps), t_len - 1)]))
        n_swing, n_double = max(4, round(0.75 * ts * fps)), max(2, round(0.25 * ts * fps))
        land = t + n_swing
        mid = min(t_len - 1, land + (n_swing + 2 * n_double) // 2)
        targets = [nominal(xy, yaw, mid, s) for s in sides]
        err = [error(k, targets[k]) for k in range(2)]
        if land >= t_len or (next_foot is None and max(err) < 1.7 * tol):  # start only for a real step
            for k in range(2):
                pos[t, k, :2], fyaw[t, k] = feet[k]
            t += 1
            continue
        k = int(np.argmax(err)) if next_foot is None else next_foot
        if err[k] < 0.5 * tol and err[1 - k] >= tol:
            k = 1 - k
        if err[k] < 0.5 * tol and err[1 - k] < tol:  # nothing left to fix: stop stepping
            next_foot = None
            continue
        tgt_xy = _keep_apart(targets[k][0], targets[k][1], feet[1 - k][0], sides[k])
        tgt_yaw = feet[1 - k][1] + float(np.clip(wrap(targets[k][1] - feet[1 - k][1]), -0.7, 0.7))
        start_xy, start_yaw = feet[k]
        for i in range(t, land + 1):
            u = (i - t) / n_swing
            a = smoothstep((u - LIFT_DELAY) / (1 - 2 * LIFT_DELAY))
            pos[i, k, :2] = (1 - a) * start_xy + a * tgt_xy
            pos[i, k, 2] = FOOT_Z + swing_height * np.sin(np.pi * u)
            fyaw[i, k] = start_yaw + a * wrap(tgt_yaw - start_yaw)
            contact[i, k] = i in (t, land)
            pos[i, 1 - k, :2], fyaw[i, 1 - k] = feet[1 - k]
        feet[k] = (tgt_xy, float(start_yaw + wrap(tgt_yaw - start_yaw)))
        steps.append((k, t, land))
        next_foot = 1 - k
        for i in range(land + 1, min(land + n_double, t_len)):
            for j in range(2):
                pos[i, j, :2], fyaw[i, j] = feet[j]
        t = land + n_double
    return FootPlan(pos, fyaw, contact, steps)
