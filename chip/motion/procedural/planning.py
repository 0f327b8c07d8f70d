"""Collision-free paths through a room (A* on the occupancy grid) and sideways-turn marking at gaps."""

from __future__ import annotations

import heapq

import numpy as np

from chip.assets.scenes import SceneLayout, cell_to_xy, xy_to_cell
from chip.motion.procedural.base import moving_average, resample_polyline

MIN_CLEARANCE = 0.22  # m from the robot's path to any box: sideways passage (half body depth + margin)
FRONTAL_CLEARANCE = 0.42  # m needed to walk facing forward (half shoulder width incl. arms + margin)


def astar(free_cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """8-connected A* on a cost grid (H, W) (inf = blocked); cells (row, col) from start to goal or None."""
    h, w = free_cost.shape
    moves = [(dr, dc, np.hypot(dr, dc)) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    g = {start: 0.0}
    parent = {start: None}
    heap = [(0.0, start)]
    done = set()
    while heap:
        _, cur = heapq.heappop(heap)
        if cur in done:
            continue
        if cur == goal:
            path = [cur]
            while parent[path[-1]] is not None:
                path.append(parent[path[-1]])
            return path[::-1]
        done.add(cur)
        for dr, dc, step in moves:
            nxt = (cur[0] + dr, cur[1] + dc)
            if not (0 <= nxt[0] < h and 0 <= nxt[1] < w) or nxt in done:
                continue
            c = free_cost[nxt]
            if not np.isfinite(c):
                continue
            ng = g[cur] + step * c
            if ng < g.get(nxt, np.inf):
                g[nxt], parent[nxt] = ng, cur
                heapq.heappush(heap, (ng + np.hypot(goal[0] - nxt[0], goal[1] - nxt[1]), nxt))
    return None


def plan_path(scene: SceneLayout, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """Smoothed collision-free polyline (K, 2) from start (2,) to goal (2,) keeping MIN_CLEARANCE, or None.

    The cost grows where clearance is below FRONTAL_CLEARANCE, so paths keep away from furniture when they can.
    """
    clear = scene.clearance()
    cost = np.where(clear >= MIN_CLEARANCE, 1.0 + 4.0 * np.maximum(FRONTAL_CLEARANCE + 0.1 - clear, 0.0), np.inf)
    (r0,), (c0,) = xy_to_cell(np.asarray(start)[None])
    (r1,), (c1,) = xy_to_cell(np.asarray(goal)[None])
    if not (np.isfinite(cost[r0, c0]) and np.isfinite(cost[r1, c1])):
        return None
    cells = astar(cost, (int(r0), int(c0)), (int(r1), int(c1)))
    if cells is None:
        return None
    rows, cols = np.array(cells).T
    pts = resample_polyline(cell_to_xy(rows, cols), 0.05)
    smooth = moving_average(pts, 9)
    smooth[0], smooth[-1] = pts[0], pts[-1]
    ok = scene.clearance_at(smooth) >= MIN_CLEARANCE - 0.03
    return smooth if ok.all() else pts


def sideways_offsets(scene: SceneLayout, path: np.ndarray, sign: float, lead: float = 0.7) -> np.ndarray:
    """Heading offset (K,) on the 1 cm resampled path: ``sign * pi/2`` through narrow places, smoothly blended.

    A place is narrow where clearance < FRONTAL_CLEARANCE; the turn starts ``lead`` m before it.
    """
    dense = resample_polyline(path, 0.01)
    narrow = scene.clearance_at(dense) < FRONTAL_CLEARANCE
    n = int(lead / 0.01)
    grown = np.convolve(narrow.astype(float), np.ones(2 * n + 1), mode="same") > 0
    blend = moving_average(grown.astype(float), n)
    return sign * (np.pi / 2) * np.clip(blend * 1.5, 0.0, 1.0)
