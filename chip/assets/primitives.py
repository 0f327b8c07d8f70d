"""Collision primitives (box, cylinder, capsule): volume, signed distance, surface sampling, MjSpec geoms.

A primitive lives in its object's frame: centre ``pos`` (3,), orientation ``quat`` (wxyz), and ``size`` in
MuJoCo's convention — box: 3 half-extents; cylinder: (radius, half-height); capsule: (radius, half-length of
the segment). Cylinder and capsule axes are the primitive's local z.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

KINDS = ("box", "cylinder", "capsule")
_MJ_TYPE = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
}


@dataclass(frozen=True)
class Primitive:
    """One collision primitive in the object frame."""

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = field(default=(1.0, 0.0, 0.0, 0.0))  # wxyz

    def __post_init__(self):
        want = {"box": 3, "cylinder": 2, "capsule": 2}
        if self.kind not in want:
            raise ValueError(f"Primitive.kind: got {self.kind!r}, expected one of {KINDS}")
        if len(self.size) != want[self.kind] or min(self.size) <= 0:
            raise ValueError(
                f"Primitive.size for {self.kind}: got {self.size}, expected {want[self.kind]} positive numbers"
            )


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def volume(p: Primitive) -> float:
    """Analytic volume [m^3]."""
    if p.kind == "box":
        return float(8 * np.prod(p.size))
    r, h = p.size
    if p.kind == "cylinder":
        return float(np.pi * r * r * 2 * h)
    return float(np.pi * r * r * 2 * h + 4 / 3 * np.pi * r**3)


def area(p: Primitive) -> float:
    """Analytic surface area [m^2]."""
    if p.kind == "box":
        a, b, c = p.size
        return float(8 * (a * b + b * c + a * c))
    r, h = p.size
    if p.kind == "cylinder":
        return float(2 * np.pi * r * 2 * h + 2 * np.pi * r * r)
    return float(2 * np.pi * r * 2 * h + 4 * np.pi * r * r)


def to_local(p: Primitive, pts: np.ndarray) -> np.ndarray:
    """Object-frame points (N, 3) -> primitive-frame points (N, 3)."""
    rot = quat_to_mat(np.array(p.quat))
    return (np.asarray(pts) - np.array(p.pos)) @ rot


def sdf(p: Primitive, pts: np.ndarray) -> np.ndarray:
    """Signed distance (N,) of object-frame points (N, 3) to the primitive (negative inside)."""
    q = to_local(p, pts)
    if p.kind == "box":
        d = np.abs(q) - np.array(p.size)
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
        return outside + np.minimum(d.max(axis=-1), 0.0)
    r, h = p.size
    if p.kind == "cylinder":
        d = np.stack([np.linalg.norm(q[:, :2], axis=-1) - r, np.abs(q[:, 2]) - h], -1)  # (N, 2)
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)
    z = np.clip(q[:, 2], -h, h)
    return np.linalg.norm(q - np.stack([0 * z, 0 * z, z], -1), axis=-1) - r


def _sample_local(p: Primitive, n: int, rng: np.random.Generator) -> np.ndarray:
    """n area-uniform points (n, 3) on the primitive surface, primitive frame."""
    if p.kind == "box":
        a = np.array(p.size)
        face_area = np.array([a[1] * a[2], a[1] * a[2], a[0] * a[2], a[0] * a[2], a[0] * a[1], a[0] * a[1]])
        face = rng.choice(6, size=n, p=face_area / face_area.sum())
        pts = rng.uniform(-1, 1, size=(n, 3)) * a
        axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
        pts[np.arange(n), axis] = sign * a[axis]
        return pts
    r, h = p.size
    side = 2 * np.pi * r * 2 * h
    caps = 2 * np.pi * r * r if p.kind == "cylinder" else 4 * np.pi * r * r
    on_side = rng.uniform(size=n) < side / (side + caps)
    phi = rng.uniform(0, 2 * np.pi, size=n)
    pts = np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-h, h, size=n)], -1)
    m = int((~on_side).sum())
    if p.kind == "cylinder":
        rad = r * np.sqrt(rng.uniform(size=m))
        ang = rng.uniform(0, 2 * np.pi, size=m)
        sign = np.where(rng.uniform(size=m) < 0.5, 1.0, -1.0)
        pts[~on_side] = np.stack([rad * np.cos(ang), rad * np.sin(ang), sign * h], -1)
    else:
        v = rng.normal(size=(m, 3))
        v = r * v / np.linalg.norm(v, axis=-1, keepdims=True)
        v[:, 2] += np.sign(v[:, 2]) * h
        pts[~on_side] = v
    return pts


def sample_surface(prims: tuple[Primitive, ...], n: int, seed: int = 0) -> np.ndarray:
    """n points (n, 3) on the outer surface of the union of ``prims`` (object frame), area-weighted.

    Points of one primitive that lie inside another are rejected, so all samples are on the union's hull.
    """
    if n <= 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    areas = np.array([area(p) for p in prims])
    out, have = [], 0
    for _ in range(50):
        m = max(2 * (n - have), 64)
        which = rng.choice(len(prims), size=m, p=areas / areas.sum())
        pts = np.zeros((m, 3))
        for i, p in enumerate(prims):
            sel = which == i
            loc = _sample_local(p, int(sel.sum()), rng)
            pts[sel] = loc @ quat_to_mat(np.array(p.quat)).T + np.array(p.pos)
        inside_other = np.zeros(m, dtype=bool)
        for i, p in enumerate(prims):
            inside_other |= (which != i) & (sdf(p, pts) < -1e-6)
        pts = pts[~inside_other]
        out.append(pts)
        have += len(pts)
        if have >= n:
            break
    return np.concatenate(out)[:n]


def union_sdf(prims: tuple[Primitive, ...], pts: np.ndarray) -> np.ndarray:
    """Signed distance (N,) to the union of primitives (min over primitives; exact outside overlaps)."""
    return np.min(np.stack([sdf(p, pts) for p in prims]), axis=0)


def add_geom(body: mujoco.MjsBody, p: Primitive, name: str, mass: float, friction: float) -> mujoco.MjsGeom:
    """Add ``p`` to an MjSpec body as a collision geom of the given mass (contact bits are the sim's job)."""
    return body.add_geom(
        name=name,
        type=_MJ_TYPE[p.kind],
        size=list(p.size) + [0.0] * (3 - len(p.size)),
        pos=list(p.pos),
        quat=list(p.quat),
        mass=mass,
        friction=[friction, 0.005, 0.0001],
    )
