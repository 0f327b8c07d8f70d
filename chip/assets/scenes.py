"""Procedural furnished rooms as lists of oriented boxes (the sim's fixed furniture slots).

A room spans about |x|, |y| <= 3.9 m, floor at z = 0, walls included in the box list. Every room has a
partition wall with one narrow opening (0.5-0.8 m) and about half have a second narrow gap between two
shelves; ``SceneLayout.gaps`` lists each gap (centre xy, width, unit normal of the passage). Tables, chairs
(seat + backrest), shelves and cabinets are placed by seeded rejection sampling so that the free space stays
connected. Rooms are deterministic by scene id: ``room_%03d`` uses seed ``index``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

MAX_SCENE_BOXES = 32
WALL_T = 0.1  # wall thickness [m]
WALL_H = 1.5  # wall height [m]
GAP_RANGE = (0.5, 0.8)  # narrow-gap width range [m]
SCENE_IDS_TRAIN: tuple[str, ...] = tuple(f"room_{i:03d}" for i in range(40))
SCENE_IDS_HELDOUT: tuple[str, ...] = tuple(f"room_{i:03d}" for i in range(40, 50))
GRID_RES = 0.05  # occupancy cell [m]
GRID_HALF = 4.0  # grid covers [-4, 4]^2
CONNECT_MARGIN = 0.15  # furniture may not cut the free floor grown by this much into pieces


@dataclass(eq=False)
class SceneLayout:
    """One room: K oriented boxes resting on the floor (walls count) and its narrow gaps."""

    scene_id: str
    box_pos: np.ndarray  # (K, 3) box centres (z = half height: boxes stand on the floor)
    box_half: np.ndarray  # (K, 3) half extents
    box_yaw: np.ndarray  # (K,) rotation about z [rad]
    box_kind: tuple[str, ...] = ()  # (K,) wall|partition|table|chair_seat|chair_back|shelf|cabinet
    gaps: np.ndarray | None = None  # (G, 5) centre x, centre y, width, passage normal nx, ny
    room_half: np.ndarray | None = None  # (2,) interior half extents of the room (default: 4 m)
    _grid: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.box_pos = np.asarray(self.box_pos, dtype=np.float64).reshape(-1, 3)
        k = len(self.box_pos)
        self.box_half = np.asarray(self.box_half, dtype=np.float64).reshape(k, 3)
        self.box_yaw = np.asarray(self.box_yaw, dtype=np.float64).reshape(k)
        self.box_kind = tuple(self.box_kind) or ("box",) * k
        if len(self.box_kind) != k:
            raise ValueError(f"scene {self.scene_id}: box_kind has {len(self.box_kind)} entries, expected {k}")
        self.gaps = np.zeros((0, 5)) if self.gaps is None else np.asarray(self.gaps, dtype=np.float64).reshape(-1, 5)
        self.room_half = np.full(2, GRID_HALF) if self.room_half is None else np.asarray(self.room_half, float)

    @property
    def num_boxes(self) -> int:
        return len(self.box_pos)

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) max box-top height over points ``xy`` (N, 2); 0 on free floor (analytic)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        inside = boxes_contain(self.box_pos, self.box_half, self.box_yaw, xy, 0.0)  # (N, K)
        tops = self.box_pos[:, 2] + self.box_half[:, 2]  # (K,)
        return np.where(inside, tops[None], 0.0).max(axis=1, initial=0.0)

    def occupancy(self, margin: float = 0.0) -> np.ndarray:
        """(H, W) bool grid over [-4, 4]^2 (cell ``GRID_RES``, row = y, col = x): boxes grown by ``margin``."""
        key = round(margin, 4)
        if key not in self._grid:
            xy = grid_centres().reshape(-1, 2)
            occ = boxes_contain(self.box_pos, self.box_half, self.box_yaw, xy, margin).any(axis=1)
            self._grid[key] = occ.reshape(grid_shape())
        return self._grid[key]

    def clearance(self) -> np.ndarray:
        """(H, W) distance [m] from each cell centre to the nearest obstacle cell."""
        if "clear" not in self._grid:
            self._grid["clear"] = ndimage.distance_transform_edt(~self.occupancy()) * GRID_RES
        return self._grid["clear"]

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) clearance looked up at points ``xy`` (N, 2) (nearest cell)."""
        r, c = xy_to_cell(np.asarray(xy).reshape(-1, 2))
        return self.clearance()[r, c]

    def spawn_points(self, n: int, seed: int = 0, clearance: float = 0.45) -> np.ndarray:
        """(n, 2) random floor points with at least ``clearance`` m to every box, in the main free region."""
        rng = np.random.default_rng(seed)
        ok = (self.clearance() >= clearance) & self.main_region()
        rows, cols = np.nonzero(ok)
        if len(rows) == 0:
            raise ValueError(f"scene {self.scene_id}: no free cell with clearance >= {clearance} m")
        pick = rng.choice(len(rows), size=n, replace=len(rows) < n)
        jitter = rng.uniform(-0.5, 0.5, size=(n, 2)) * GRID_RES
        return cell_to_xy(rows[pick], cols[pick]) + jitter

    def main_region(self, margin: float = 0.15) -> np.ndarray:
        """(H, W) bool: the largest connected free region inside the room, obstacles grown by ``margin``."""
        key = ("main", round(margin, 4))
        if key not in self._grid:
            xy = grid_centres()
            inside = (np.abs(xy[..., 0]) < self.room_half[0]) & (np.abs(xy[..., 1]) < self.room_half[1])
            labels, n = ndimage.label(~self.occupancy(margin) & inside)
            if n == 0:
                self._grid[key] = np.zeros(grid_shape(), bool)
            else:
                sizes = ndimage.sum(np.ones_like(labels), labels, index=np.arange(1, n + 1))
                self._grid[key] = labels == (1 + int(np.argmax(sizes)))
        return self._grid[key]


def grid_shape() -> tuple[int, int]:
    n = int(round(2 * GRID_HALF / GRID_RES))
    return n, n


def grid_centres() -> np.ndarray:
    """(H, W, 2) xy of the grid cell centres."""
    h, w = grid_shape()
    xs = -GRID_HALF + GRID_RES * (np.arange(w) + 0.5)
    ys = -GRID_HALF + GRID_RES * (np.arange(h) + 0.5)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx, gy], -1)


def xy_to_cell(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row, col (N,) of the cells holding points (N, 2) (clipped to the grid)."""
    h, w = grid_shape()
    col = np.clip(((xy[:, 0] + GRID_HALF) / GRID_RES).astype(int), 0, w - 1)
    row = np.clip(((xy[:, 1] + GRID_HALF) / GRID_RES).astype(int), 0, h - 1)
    return row, col


def cell_to_xy(row: np.ndarray, col: np.ndarray) -> np.ndarray:
    """(N, 2) centres of cells (row, col)."""
    return np.stack([-GRID_HALF + GRID_RES * (col + 0.5), -GRID_HALF + GRID_RES * (row + 0.5)], -1)


def boxes_contain(pos: np.ndarray, half: np.ndarray, yaw: np.ndarray, xy: np.ndarray, margin: float) -> np.ndarray:
    """(N, K) whether points (N, 2) lie in the xy footprints of K oriented boxes grown by ``margin``."""
    d = xy[:, None, :] - pos[None, :, :2]  # (N, K, 2)
    c, s = np.cos(yaw)[None], np.sin(yaw)[None]
    lx = c * d[..., 0] + s * d[..., 1]
    ly = -s * d[..., 0] + c * d[..., 1]
    return (np.abs(lx) <= half[None, :, 0] + margin) & (np.abs(ly) <= half[None, :, 1] + margin)


def _footprint_overlaps(pos, half, yaw, new_pos, new_half, new_yaw, margin) -> bool:
    """Conservative overlap test of a new box footprint against existing ones (sampled corners + centre)."""
    if len(pos) == 0:
        return False
    c, s = np.cos(new_yaw), np.sin(new_yaw)
    u = np.linspace(-1, 1, 5)
    loc = np.stack(np.meshgrid(u, u), -1).reshape(-1, 2) * new_half[:2]  # (25, 2)
    pts = new_pos[:2] + loc @ np.array([[c, -s], [s, c]]).T
    hit = boxes_contain(np.asarray(pos), np.asarray(half), np.asarray(yaw), pts, margin).any()
    # and the reverse: existing boxes' centres inside the new one
    back = boxes_contain(new_pos[None], new_half[None], np.array([new_yaw]), np.asarray(pos)[:, :2], margin).any()
    return bool(hit or back)


class _Builder:
    """Accumulates boxes for one room."""

    def __init__(self):
        self.pos, self.half, self.yaw, self.kind = [], [], [], []
        self.masks: list[np.ndarray] = []  # per box (H*W,) footprint grown by CONNECT_MARGIN
        self._xy = grid_centres().reshape(-1, 2)

    def add(self, kind: str, xy, half, yaw: float = 0.0) -> None:
        self.pos.append(np.array([xy[0], xy[1], half[2]], dtype=np.float64))
        self.half.append(np.asarray(half, dtype=np.float64))
        self.yaw.append(float(yaw))
        self.kind.append(kind)
        self.masks.append(
            boxes_contain(self.pos[-1][None], self.half[-1][None], np.array([yaw]), self._xy, CONNECT_MARGIN)[:, 0]
        )

    def pop(self, n: int) -> None:
        for lst in (self.pos, self.half, self.yaw, self.kind, self.masks):
            del lst[-n:]

    def connected(self) -> bool:
        """Whether the free floor (boxes grown by CONNECT_MARGIN) is one region (ignoring specks < 0.1 m^2)."""
        occ = np.logical_or.reduce(self.masks)
        labels, n = ndimage.label(~occ.reshape(grid_shape()))
        sizes = ndimage.sum(np.ones_like(labels), labels, index=np.arange(1, n + 1))
        inside = int((sizes * GRID_RES**2 >= 0.1).sum())
        return inside <= 2  # the room interior + the outside of the walls

    def fits(self, xy, half, yaw, margin: float, room_half: np.ndarray, keep_free: list) -> bool:
        c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
        ext = np.array([c * half[0] + s * half[1], s * half[0] + c * half[1]])
        if np.any(np.abs(xy) + ext > room_half):
            return False
        for centre, radius in keep_free:
            if np.linalg.norm(np.asarray(xy) - centre) < radius + ext.max():
                return False
        new = np.array([xy[0], xy[1], half[2]])
        keep = [i for i, k in enumerate(self.kind) if k != "wall"]  # walls: handled by the room bound above
        pos, hl, yw = ([v[i] for i in keep] for v in (self.pos, self.half, self.yaw))
        return not _footprint_overlaps(pos, hl, yw, new, np.asarray(half), yaw, margin)


def _partition(b: _Builder, rng, room_half: np.ndarray) -> np.ndarray:
    """A wall across the room with one narrow opening; returns the gap row (5,)."""
    axis = int(rng.integers(2))  # 0: wall at x = c spanning y; 1: wall at y = c spanning x
    other = 1 - axis
    c = rng.uniform(-0.3, 0.3) * room_half[axis]
    width = rng.uniform(*GAP_RANGE)
    g = rng.uniform(-room_half[other] + 1.0, room_half[other] - 1.0)
    lo_len = g - width / 2 + room_half[other]
    hi_len = room_half[other] - (g + width / 2)
    for start, length in ((-room_half[other], lo_len), (g + width / 2, hi_len)):
        centre = np.zeros(2)
        centre[axis], centre[other] = c, start + length / 2
        half = np.zeros(3)
        half[axis], half[other], half[2] = WALL_T / 2, length / 2, WALL_H / 2
        b.add("partition", centre, half)
    gap_xy = np.zeros(2)
    gap_xy[axis], gap_xy[other] = c, g
    normal = np.eye(2)[axis]
    return np.array([gap_xy[0], gap_xy[1], width, normal[0], normal[1]])


def _shelf_gap(b: _Builder, rng, room_half: np.ndarray, keep_free: list) -> np.ndarray | None:
    """Two free-standing shelves side by side with a narrow gap between them; gap row (5,) or None."""
    for _ in range(30):
        width = rng.uniform(*GAP_RANGE)
        yaw = float(rng.choice([0.0, np.pi / 2]))
        half = np.array([rng.uniform(0.4, 0.7), 0.2, rng.uniform(0.6, 0.9)])
        centre = rng.uniform(-room_half + 1.2, room_half - 1.2)
        along = np.array([np.cos(yaw), np.sin(yaw)])
        off = half[0] + width / 2
        a, c = centre - off * along, centre + off * along
        if b.fits(a, half, yaw, 0.3, room_half, keep_free) and b.fits(c, half, yaw, 0.3, room_half, keep_free):
            b.add("shelf", a, half, yaw)
            b.add("shelf", c, half, yaw)
            if not b.connected():
                b.pop(2)
                continue
            normal = np.array([-along[1], along[0]])
            return np.array([centre[0], centre[1], width, normal[0], normal[1]])
    return None


def _furniture(b: _Builder, rng, room_half: np.ndarray, keep_free: list) -> None:
    """Tables with chairs, wall shelves and cabinets, placed by rejection sampling."""

    def place(kind: str, half, yaw_choices=None, near_wall=False, tries=40):
        for _ in range(tries):
            yaw = float(rng.choice(yaw_choices)) if yaw_choices is not None else rng.uniform(-np.pi, np.pi)
            if near_wall:
                side = int(rng.integers(4))
                xy = rng.uniform(-room_half + 0.5, room_half - 0.5)
                axis, sign = side % 2, 1 if side < 2 else -1
                yaw = np.pi / 2 if axis == 0 else 0.0
                xy[axis] = sign * (room_half[axis] - half[1] - 0.01)
            else:
                xy = rng.uniform(-room_half + 0.4, room_half - 0.4)
            if b.fits(xy, half, yaw, 0.35 if kind == "table" else 0.15, room_half, keep_free):
                b.add(kind, xy, half, yaw)
                if b.connected():
                    return xy, yaw
                b.pop(1)
        return None

    for _ in range(int(rng.integers(1, 4))):
        half = np.array([rng.uniform(0.4, 0.7), rng.uniform(0.3, 0.45), rng.uniform(0.36, 0.39)])
        t = place("table", half, yaw_choices=np.linspace(0, np.pi, 7))
        if t is None:
            continue
        for _ in range(int(rng.integers(1, 4))):
            if len(b.pos) > MAX_SCENE_BOXES - 8:
                break
            _chair(b, rng, room_half, keep_free, t[0], t[1], half)
    for _ in range(int(rng.integers(1, 4))):
        if len(b.pos) < MAX_SCENE_BOXES - 2:
            place("shelf", np.array([rng.uniform(0.3, 0.6), 0.18, rng.uniform(0.7, 0.95)]), near_wall=True)
    for _ in range(int(rng.integers(1, 4))):
        if len(b.pos) < MAX_SCENE_BOXES - 1:
            place("cabinet", np.array([rng.uniform(0.2, 0.4), rng.uniform(0.2, 0.3), rng.uniform(0.25, 0.45)]))


def _chair(b: _Builder, rng, room_half, keep_free, t_xy, t_yaw, t_half) -> None:
    """A chair (seat + backrest) at one of a table's long sides, facing the table."""
    side = 1 if rng.uniform() < 0.5 else -1
    along = rng.uniform(-0.5, 0.5) * t_half[0]
    c, s = np.cos(t_yaw), np.sin(t_yaw)
    normal = side * np.array([-s, c])
    xy = np.asarray(t_xy) + along * np.array([c, s]) + (t_half[1] + 0.32) * normal
    seat = np.array([0.22, 0.22, 0.23])
    if not b.fits(xy + 0.02 * normal, np.array([0.22, 0.24, 0.45]), t_yaw, 0.08, room_half, keep_free):
        return
    b.add("chair_seat", xy, seat, t_yaw)
    back_xy = xy + 0.24 * normal
    b.add("chair_back", back_xy, np.array([0.22, 0.02, 0.45]), t_yaw)
    if not b.connected():
        b.pop(2)


def _walls(b: _Builder, room_half: np.ndarray) -> None:
    hx, hy = room_half
    for sx in (-1, 1):
        b.add("wall", (sx * (hx + WALL_T / 2), 0.0), (WALL_T / 2, hy + WALL_T, WALL_H / 2))
    for sy in (-1, 1):
        b.add("wall", (0.0, sy * (hy + WALL_T / 2)), (hx, WALL_T / 2, WALL_H / 2))


def make_scene(seed: int, scene_id: str | None = None) -> SceneLayout:
    """Generate one furnished room from ``seed`` (same seed, same room)."""
    rng = np.random.default_rng([seed, 7919])
    room_half = rng.uniform(2.8, 3.8, size=2)
    b = _Builder()
    _walls(b, room_half)
    gaps = [_partition(b, rng, room_half)]
    keep_free = [(gaps[0][:2], 1.1)]
    if rng.uniform() < 0.5:
        g = _shelf_gap(b, rng, room_half, keep_free)
        if g is not None:
            gaps.append(g)
            keep_free.append((g[:2], 1.0))
    _furniture(b, rng, room_half, keep_free)
    layout = SceneLayout(
        scene_id or f"room_{seed:03d}",
        np.array(b.pos),
        np.array(b.half),
        np.array(b.yaw),
        tuple(b.kind),
        np.array(gaps),
        room_half,
    )
    assert layout.num_boxes <= MAX_SCENE_BOXES, layout.num_boxes
    return layout


_CACHE: dict[str, SceneLayout] = {}


def get_scene(scene_id: str) -> SceneLayout:
    """The room ``room_%03d`` (cached); a bad id gets the valid pattern."""
    valid = SCENE_IDS_TRAIN + SCENE_IDS_HELDOUT
    if not (scene_id.startswith("room_") and scene_id[5:].isdigit()):
        raise KeyError(f"unknown scene id {scene_id!r}; expected 'room_%03d', e.g. {valid[0]!r}..{valid[-1]!r}")
    if scene_id not in _CACHE:
        _CACHE[scene_id] = make_scene(int(scene_id[5:]), scene_id)
    return _CACHE[scene_id]


def to_arrays(layouts: list[SceneLayout], max_boxes: int = MAX_SCENE_BOXES):
    """Pad S layouts to ``max_boxes`` slots: pos (S, K, 3), half (S, K, 3), yaw (S, K), valid (S, K) bool.

    Unused slots get half extents 0, yaw 0, ``valid`` False and a position far below the floor.
    """
    s = len(layouts)
    pos = np.zeros((s, max_boxes, 3))
    pos[..., 2] = -10.0
    half = np.zeros((s, max_boxes, 3))
    yaw = np.zeros((s, max_boxes))
    valid = np.zeros((s, max_boxes), dtype=bool)
    for i, lay in enumerate(layouts):
        k = lay.num_boxes
        if k > max_boxes:
            raise ValueError(f"scene {lay.scene_id}: {k} boxes exceed max_boxes={max_boxes}")
        pos[i, :k], half[i, :k], yaw[i, :k], valid[i, :k] = lay.box_pos, lay.box_half, lay.box_yaw, True
    return pos, half, yaw, valid
