"""Free-floor point pools of the furnished rooms and goal sampling on them.

Every start, object position and target is a *pool point* of the env's room: a cell centre of the room's
occupancy grid (``chip.assets.scenes``, 5 cm cells) that lies in the room's largest connected free region
(obstacles grown by 0.15 m, so any two pool points are connected by free floor) with at least ``clearance`` m
to every furniture box. Each pool point carries its clearance, so a larger footprint (an object) can ask for more.
A target is drawn uniformly among the pool points whose distance to a centre lies in [d_min, d_max] and whose
clearance suffices; if none does, the admissible point whose distance is nearest to the range is taken.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from chip.assets.scenes import (
    MAX_SCENE_BOXES,
    SCENE_IDS_HELDOUT,
    SCENE_IDS_TRAIN,
    cell_to_xy,
    get_scene,
    to_arrays,
)

SPLITS = {"train": SCENE_IDS_TRAIN, "heldout": SCENE_IDS_HELDOUT}


def split_scenes(split: str, scenes=None) -> tuple[str, ...]:
    """The room ids of ``split`` ('train' | 'heldout'); ``scenes`` (a subset of the split) narrows them."""
    if split not in SPLITS:
        raise ValueError(f"env.split={split!r}; expected one of {sorted(SPLITS)}")
    ids = SPLITS[split]
    if scenes:
        bad = [s for s in scenes if s not in ids]
        if bad:
            raise ValueError(f"env.scenes {bad} are not in split {split!r} (rooms {ids[0]}..{ids[-1]})")
        ids = tuple(scenes)
    return ids


@dataclass
class ScenePools:
    """S rooms: furniture arrays (the sim's slots) and P free-floor pool points each, on one device."""

    scene_ids: tuple[str, ...]
    box_pos: torch.Tensor  # (S, K, 3)
    box_half: torch.Tensor  # (S, K, 3)
    box_yaw: torch.Tensor  # (S, K)
    box_valid: torch.Tensor  # (S, K) bool
    points: torch.Tensor  # (S, P, 2) free-floor xy
    clearance: torch.Tensor  # (S, P) distance to the nearest box [m]
    point_valid: torch.Tensor  # (S, P) bool (rooms with fewer than P free cells are padded)

    @classmethod
    def build(
        cls,
        scene_ids,
        num_points: int,
        min_clearance: float,
        device: str,
        seed: int = 0,
        max_boxes: int = MAX_SCENE_BOXES,
    ) -> ScenePools:
        layouts = [get_scene(s) for s in scene_ids]
        pos, half, yaw, valid = to_arrays(layouts, max_boxes)
        half = np.where(valid[..., None], half, 0.1)  # the sim refuses zero half sizes; unused slots are parked
        rng = np.random.default_rng(seed)
        pts = np.zeros((len(layouts), num_points, 2))
        clr = np.zeros((len(layouts), num_points))
        ok = np.zeros((len(layouts), num_points), dtype=bool)
        for i, lay in enumerate(layouts):
            rows, cols = np.nonzero((lay.clearance() >= min_clearance) & lay.main_region())
            if len(rows) == 0:
                raise ValueError(f"scene {lay.scene_id}: no free cell with clearance >= {min_clearance} m")
            pick = rng.permutation(len(rows))[:num_points]
            n = len(pick)
            pts[i, :n] = cell_to_xy(rows[pick], cols[pick])
            clr[i, :n] = lay.clearance()[rows[pick], cols[pick]]
            ok[i, :n] = True
        t = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt, device=device)  # noqa: E731
        return cls(tuple(scene_ids), t(pos), t(half), t(yaw), t(valid, torch.bool), t(pts), t(clr), t(ok, torch.bool))

    @property
    def num_scenes(self) -> int:
        return len(self.scene_ids)


def sample_point(
    points: torch.Tensor,
    admissible: torch.Tensor,
    centre: torch.Tensor,
    d_min: float | torch.Tensor,
    d_max: float | torch.Tensor,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """One pool point per row (E, 2): uniform among ``admissible`` (E, P) points of ``points`` (E, P, 2) at planar
    distance [d_min, d_max] from ``centre`` (E, 2); where none is in range, the admissible point nearest the range."""
    d = (points - centre[:, None]).norm(dim=-1)  # (E, P)
    lo, hi = (torch.as_tensor(x, dtype=d.dtype, device=d.device).reshape(-1, 1) for x in (d_min, d_max))  # (E|1, 1)
    in_range = admissible & (d >= lo) & (d <= hi)
    score = torch.rand(d.shape, device=d.device, generator=generator)
    pick = torch.where(in_range, score, -1.0).argmax(-1)  # (E,) uniform among the in-range points
    miss = (lo - d).clamp(min=0) + (d - hi).clamp(min=0)
    nearest = torch.where(admissible, miss, torch.inf).argmin(-1)
    pick = torch.where(in_range.any(-1), pick, nearest)
    return points.gather(1, pick[:, None, None].expand(-1, 1, 2))[:, 0]
