"""Triangle-mesh helpers: load an OBJ/STL, convert (units, up axis), centre, resize, decimate, save.

Converted meshes are stored in the object frame (metres, z-up, origin at the bounding-box centre).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

# Y-up (Sweet Home 3D, most DCC tools) to z-up: x stays, old y becomes z, old z becomes -y.
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def load_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of a mesh file (all parts merged)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mesh file not found")
    try:
        mesh = trimesh.load(str(path), force="mesh", skip_materials=True, process=False)
    except Exception as err:  # trimesh raises many types
        raise ValueError(f"{path}: cannot read mesh ({err})") from err
    if len(mesh.faces) == 0:
        raise ValueError(f"{path}: field 'faces' is empty; expected a triangle mesh")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def to_object_frame(verts: np.ndarray, unit_scale: float = 1.0, up: str = "z", yaw_deg: float = 0.0) -> np.ndarray:
    """Scale by ``unit_scale`` (e.g. 0.01 for cm), rotate ``up`` ('y'|'z') to z-up, yaw, centre the bbox."""
    if up not in ("y", "z"):
        raise ValueError(f"up: got {up!r}, expected 'y' or 'z'")
    v = np.asarray(verts, dtype=np.float64) * unit_scale
    if up == "y":
        v = v @ _Y_UP_TO_Z_UP.T
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    v = v @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    return v - 0.5 * (v.min(axis=0) + v.max(axis=0))


def resize(verts: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Scale centred vertices (V, 3) per axis so the bounding box has full extents ``size`` (3,)."""
    ext = verts.max(axis=0) - verts.min(axis=0)
    return verts * (np.asarray(size) / np.maximum(ext, 1e-9))


def decimate(verts: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to at most ~``max_faces`` (needs the optional ``fast_simplification``)."""
    if len(faces) <= max_faces:
        return verts, faces
    import fast_simplification  # optional, only for converting new meshes

    ratio = 1.0 - max_faces / len(faces)
    v, f = fast_simplification.simplify(verts.astype(np.float32), faces.astype(np.int32), target_reduction=ratio)
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def save_obj(path: str | Path, verts: np.ndarray, faces: np.ndarray) -> None:
    """Write a plain OBJ (4-decimal metres)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
