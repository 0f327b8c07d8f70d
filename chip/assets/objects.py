"""Object assets: the four OMOMO-style objects, a transport box, and user-registered meshes.

Object frame: origin at the geometric centre of the collision bounding box, z-up, metres; so an object
resting upright on the floor has its origin at ``rest_height = size[2] / 2``. Collision is a few fitted
primitives (mesh-free, fast in the batched sim); visual meshes (optional) are converted Sweet Home 3D
furniture under ``assets/objects/<id>/`` (licence in the ``LICENSE.txt`` beside each mesh).
Chair convention: the backrest is on the -x side (a robot pushing the chair stands at -x, facing +x).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from chip import ASSETS_DIR
from chip.assets import meshes
from chip.assets.primitives import Primitive, add_geom, quat_to_mat, sample_surface, volume

OBJECTS_DIR: Path = ASSETS_DIR / "objects"


@dataclass(eq=False)
class ObjectAsset:
    """A rigid object: collision primitives, mass, friction, licence and an optional visual mesh."""

    name: str
    primitives: tuple[Primitive, ...]
    mass: float  # kg
    friction: float  # sliding
    license: str
    source: str = ""
    visual_file: Path | None = None  # OBJ in the object frame
    rgba: tuple[float, float, float, float] = (0.7, 0.6, 0.45, 1.0)
    _mesh: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min/max corners of the collision primitives (sampled-free, from analytic extents)."""
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for p in self.primitives:
            corners = _primitive_corners(p)
            lo, hi = np.minimum(lo, corners.min(0)), np.maximum(hi, corners.max(0))
        return np.stack([lo, hi])

    @property
    def size(self) -> np.ndarray:
        """(3,) full bounding-box extents [m]."""
        b = self.bounds
        return b[1] - b[0]

    @property
    def rest_height(self) -> float:
        """z of the origin when the object rests upright on the floor."""
        return float(-self.bounds[0, 2])

    def surface_points(self, n: int, seed: int = 0) -> np.ndarray:
        """(n, 3) points on the collision surface (object frame), area-uniform, deterministic by seed."""
        return sample_surface(self.primitives, n, seed)

    def visual_mesh(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(verts (V, 3), faces (F, 3)) of the visual mesh, or None when there is none."""
        if self._mesh is None and self.visual_file is not None and Path(self.visual_file).is_file():
            self._mesh = meshes.load_mesh(self.visual_file)
        return self._mesh

    def add_to_body(
        self, spec: mujoco.MjSpec, body: mujoco.MjsBody, prefix: str, visual: bool = False
    ) -> list[mujoco.MjsGeom]:
        """Add the collision geoms (mass split by volume) and, if ``visual``, the visual mesh to ``body``.

        Collision geoms keep MuJoCo's default contact bits (the sim builder sets them) and go to group 3
        when a visual mesh is added (group 0 otherwise); the mesh geom has contype = conaffinity = 0,
        group 2 and no mass. Returns the collision geoms.
        """
        vols = np.array([volume(p) for p in self.primitives])
        geoms = []
        mesh = self.visual_mesh() if visual else None
        for i, (p, v) in enumerate(zip(self.primitives, vols)):
            g = add_geom(body, p, f"{prefix}{self.name}_col{i}", self.mass * v / vols.sum(), self.friction)
            g.rgba = list(self.rgba)
            g.group = 3 if mesh is not None else 0
            geoms.append(g)
        if mesh is not None:
            mesh_name = f"{prefix}{self.name}_mesh"
            spec.add_mesh(name=mesh_name, uservert=mesh[0].ravel().tolist(), userface=mesh[1].ravel().tolist())
            body.add_geom(
                name=f"{prefix}{self.name}_visual",
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=mesh_name,
                contype=0,
                conaffinity=0,
                group=2,
                mass=0.0,
                rgba=list(self.rgba),
            )
        return geoms


def _primitive_corners(p: Primitive) -> np.ndarray:
    """(8, 3) corners of the primitive's local bounding box, in the object frame."""
    if p.kind == "box":
        half = np.array(p.size)
    else:
        r, h = p.size
        half = np.array([r, r, h + (r if p.kind == "capsule" else 0.0)])
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return (signs * half) @ quat_to_mat(np.array(p.quat)).T + np.array(p.pos)


def box_prim(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Primitive:
    """Axis-aligned box primitive spanning corners ``lo`` .. ``hi``."""
    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    return Primitive("box", tuple((0.5 * (hi_a - lo_a)).tolist()), tuple((0.5 * (hi_a + lo_a)).tolist()))


def table_primitives(size: tuple[float, float, float], top: float = 0.04, leg: float = 0.05) -> tuple:
    """Table: top slab + 4 square legs inset by half a leg width; centred bbox of full extents ``size``."""
    hx, hy, hz = (s / 2 for s in size)
    prims = [box_prim((-hx, -hy, hz - top), (hx, hy, hz))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * (hx - leg), sy * (hy - leg)
            prims.append(box_prim((cx - leg / 2, cy - leg / 2, -hz), (cx + leg / 2, cy + leg / 2, hz - top)))
    return tuple(prims)


def chair_primitives(
    size: tuple[float, float, float], seat_h: float = 0.46, seat_t: float = 0.04, leg: float = 0.04
) -> tuple:
    """Chair: seat, backrest at -x (full width), 4 legs; centred bbox of full extents ``size``."""
    hx, hy, hz = (s / 2 for s in size)
    z_seat = -hz + seat_h
    prims = [
        box_prim((-hx, -hy, z_seat - seat_t), (hx, hy, z_seat)),
        box_prim((-hx, -hy, z_seat), (-hx + 0.04, hy, hz)),
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * (hx - leg / 2), sy * (hy - leg / 2)
            prims.append(box_prim((cx - leg / 2, cy - leg / 2, -hz), (cx + leg / 2, cy + leg / 2, z_seat - seat_t)))
    return tuple(prims)


CC0 = "CC0-1.0"
CCBY = "CC-BY-3.0"


def _builtin() -> dict[str, ObjectAsset]:
    def vis(name: str) -> Path:
        return OBJECTS_DIR / name / "visual.obj"

    return {
        "box": ObjectAsset(
            "box",
            (box_prim((-0.2, -0.2, -0.2), (0.2, 0.2, 0.2)),),
            3.0,
            0.8,
            CCBY,
            "Sweet Home 3D furniture, Scopia 'cardboard-box' (CC-BY-3.0, Scopia Visual Interfaces Systems)",
            vis("box"),
            (0.76, 0.6, 0.42, 1.0),
        ),
        "trashcan": ObjectAsset(
            "trashcan",
            (Primitive("cylinder", (0.18, 0.275)),),
            4.0,
            0.6,
            CC0,
            "Sweet Home 3D furniture, BlendSwap-CC-0 'dustbin' (CC0)",
            vis("trashcan"),
            (0.35, 0.4, 0.45, 1.0),
        ),
        "plasticbox": ObjectAsset(
            "plasticbox",
            (box_prim((-0.275, -0.2, -0.16), (0.275, 0.2, 0.16)),),
            2.5,
            0.6,
            CC0,
            "Sweet Home 3D furniture, BlendSwap-CC-0 'crate' (CC0)",
            vis("plasticbox"),
            (0.2, 0.45, 0.8, 1.0),
        ),
        "largetable": ObjectAsset(
            "largetable",
            table_primitives((1.2, 0.7, 0.75)),
            15.0,
            0.5,
            CC0,
            "Sweet Home 3D furniture, BlendSwap-CC-0 'table' (CC0)",
            vis("largetable"),
            (0.6, 0.45, 0.3, 1.0),
        ),
        "woodchair": ObjectAsset(
            "woodchair",
            chair_primitives((0.46, 0.46, 0.88)),
            5.0,
            0.5,
            CC0,
            "Sweet Home 3D furniture, BlendSwap-CC-0 'chair' (CC0)",
            vis("woodchair"),
            (0.55, 0.38, 0.22, 1.0),
        ),
    }


OBJECT_ASSETS: dict[str, ObjectAsset] = _builtin()


def get_object(object_id: str) -> ObjectAsset:
    """The registered asset ``object_id``; a typo gets the list of valid ids."""
    if object_id not in OBJECT_ASSETS:
        raise KeyError(f"unknown object asset {object_id!r}; valid ids: {sorted(OBJECT_ASSETS)}")
    return OBJECT_ASSETS[object_id]


def register_object(
    name: str,
    mesh_file: str | Path,
    mass: float,
    friction: float = 0.6,
    license: str = "unknown",
    unit_scale: float = 1.0,
    up: str = "z",
    size: tuple[float, float, float] | None = None,
    primitives: tuple[Primitive, ...] | None = None,
    overwrite: bool = False,
) -> ObjectAsset:
    """Register a user OBJ/STL as an object asset.

    The mesh is scaled by ``unit_scale`` (0.01 for centimetres), turned z-up (``up='y'`` for Y-up files),
    centred on its bounding box and optionally resized to full extents ``size``. Collision is
    ``primitives`` if given, else one box fitted to the mesh's bounding box.
    """
    if name in OBJECT_ASSETS and not overwrite:
        raise KeyError(f"object asset {name!r} already registered; pass overwrite=True to replace it")
    if mass <= 0:
        raise ValueError(f"register_object({name!r}): mass must be > 0 kg, got {mass}")
    verts, faces = meshes.load_mesh(mesh_file)
    verts = meshes.to_object_frame(verts, unit_scale, up)
    if size is not None:
        verts = meshes.resize(verts, np.asarray(size, float))
    if primitives is None:
        primitives = (box_prim(tuple(verts.min(0)), tuple(verts.max(0))),)
    asset = ObjectAsset(name, tuple(primitives), float(mass), float(friction), license, str(mesh_file))
    asset._mesh = (verts, faces)
    OBJECT_ASSETS[name] = asset
    return asset
