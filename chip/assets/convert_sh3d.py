"""Convert the Sweet Home 3D furniture meshes (Debian ``sweethome3d-furniture``) used by CHIP's objects.

Run once by a developer (the results under ``assets/objects/`` are committed; CI never needs the package):

    apt-get download sweethome3d-furniture && dpkg -x sweethome3d-furniture_*.deb /tmp/sh3d
    python -m chip.assets.convert_sh3d /tmp/sh3d/usr/share/sweethome3d/furniture

Each mesh is read from its ``.sh3f`` catalogue (a zip), turned z-up, yawed so the object faces the CHIP
convention, resized to the collision bounding box of the asset, decimated and written as ``visual.obj``
with a ``LICENSE.txt``. Decimation needs the optional ``fast_simplification`` package.
"""

from __future__ import annotations

import argparse
import tempfile
import zipfile
from pathlib import Path

from chip.assets import meshes
from chip.assets.objects import OBJECT_ASSETS, OBJECTS_DIR

# asset id -> (catalogue file, OBJ path inside it, yaw [deg] applied after z-up, licence, attribution)
SOURCES: dict[str, tuple[str, str, float, str, str]] = {
    "box": (
        "Scopia.sh3f",
        "scopia/cardboard-box/cardboard-box.obj",
        0.0,
        "CC-BY-3.0",
        "Scopia Visual Interfaces Systems, s.l. (http://www.scopia.es), 2010-2012",
    ),
    "trashcan": (
        "BlendSwap-CC-0.sh3f",
        "blendswap-cc-0/dustbin/dustbin.obj",
        0.0,
        "CC0-1.0",
        "BlendSwap contributors / eTeks (Sweet Home 3D), CC0",
    ),
    "plasticbox": (
        "BlendSwap-CC-0.sh3f",
        "blendswap-cc-0/crate/crate.obj",
        0.0,
        "CC0-1.0",
        "BlendSwap contributors / eTeks (Sweet Home 3D), CC0",
    ),
    "largetable": (
        "BlendSwap-CC-0.sh3f",
        "blendswap-cc-0/table/table.obj",
        0.0,
        "CC0-1.0",
        "BlendSwap contributors / eTeks (Sweet Home 3D), CC0",
    ),
    "woodchair": (
        "BlendSwap-CC-0.sh3f",
        "blendswap-cc-0/chair/chair.obj",
        90.0,
        "CC0-1.0",
        "BlendSwap contributors / eTeks (Sweet Home 3D), CC0",
    ),
}
MAX_FACES = 3000


def convert(furniture_dir: Path, asset_id: str, yaw: float | None = None) -> Path:
    """Convert one asset's mesh; returns the written OBJ path."""
    cat, inner, yaw0, lic, who = SOURCES[asset_id]
    with zipfile.ZipFile(furniture_dir / cat) as zf, tempfile.TemporaryDirectory() as tmp:
        zf.extract(inner, tmp)
        verts, faces = meshes.load_mesh(Path(tmp) / inner)
    verts = meshes.to_object_frame(verts, 1.0, "y", yaw0 if yaw is None else yaw)
    verts = meshes.resize(verts, OBJECT_ASSETS[asset_id].size)
    verts, faces = meshes.decimate(verts, faces, MAX_FACES)
    out = OBJECTS_DIR / asset_id / "visual.obj"
    meshes.save_obj(out, verts, faces)
    (out.parent / "LICENSE.txt").write_text(
        f"visual.obj: converted (z-up, resized to {OBJECT_ASSETS[asset_id].size.round(3).tolist()} m, "
        f"decimated to {len(faces)} triangles) from Sweet Home 3D furniture library '{cat}', "
        f"file '{inner}', as packaged by Debian (sweethome3d-furniture 1.8).\n"
        f"Licence: {lic}. Attribution: {who}.\n"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("furniture_dir", type=Path, help="folder holding the .sh3f catalogues")
    ap.add_argument("--only", nargs="*", default=sorted(SOURCES))
    args = ap.parse_args()
    for asset_id in args.only:
        print(asset_id, convert(args.furniture_dir, asset_id))


if __name__ == "__main__":
    main()
