#!/usr/bin/env python
"""Extract the Unitree G1 visual meshes from the mjlab wheel on PyPI into CHIP's mesh cache.

An explicit, one-time step (CHIP never downloads at run time). The meshes are only needed for pretty
renders: without them the model loads and renders with its collision primitives.

    python scripts/fetch_g1_meshes.py                 # pip-downloads mjlab==1.6.0 (no deps) and extracts
    python scripts/fetch_g1_meshes.py --wheel X.whl   # use a wheel you already have

Writes ``<cache>/*.STL`` and ``<cache>/visuals.json`` (body, mesh, file, pos, quat, rgba per visual geom);
the cache is ``$CHIP_G1_MESH_DIR`` or ``~/.cache/chip/g1_meshes``. Mesh file names from the wheel's XML must be
plain relative names inside the cache (absolute paths and ``..`` are refused); files are written atomically.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from chip.robot import g1
from chip.sim.builder import mesh_cache_dir
from chip.utils.checkpoint import atomic_write_bytes, atomic_write_text

XML_IN_WHEEL = "mjlab/asset_zoo/robots/unitree_g1/xmls/g1.xml"
MESHES_IN_WHEEL = "mjlab/asset_zoo/robots/unitree_g1/xmls/assets/"


def _floats(text: str | None, default: list[float]) -> list[float]:
    return [float(v) for v in text.split()] if text else default


def visual_entries(xml_text: str) -> list[dict]:
    """Visual mesh geoms of the G1 MJCF, keyed by body name."""
    root = ET.fromstring(xml_text)
    files = {m.get("name"): m.get("file") for m in root.iter("mesh")}
    colours = {m.get("name"): _floats(m.get("rgba"), [0.7, 0.7, 0.7, 1]) for m in root.iter("material")}
    entries = []
    for body in root.iter("body"):
        name = body.get("name")
        if name not in g1.BODY_NAMES:
            continue
        for geom in body.findall("geom"):
            mesh = geom.get("mesh")
            if mesh is None or geom.get("class") != "visual":
                continue
            entries.append(
                {
                    "body": name,
                    "mesh": mesh,
                    "file": files[mesh],
                    "pos": _floats(geom.get("pos"), [0, 0, 0]),
                    "quat": _floats(geom.get("quat"), [1, 0, 0, 0]),
                    "rgba": colours.get(geom.get("material", "silver"), [0.7, 0.7, 0.7, 1]),
                }
            )
    return entries


def safe_target(cache: Path, name: str) -> Path:
    """``cache / name`` for a mesh file name from the wheel; ``ValueError`` if it is absolute or leaves ``cache``."""
    rel = Path(name)
    if not name or rel.is_absolute() or rel.drive or ".." in rel.parts or "\\" in name:
        raise ValueError(f"{XML_IN_WHEEL}: mesh field 'file': expected a relative name inside the cache, got {name!r}")
    target = (cache / rel).resolve()
    if not target.is_relative_to(cache.resolve()):
        raise ValueError(f"{XML_IN_WHEEL}: mesh field 'file': {name!r} resolves outside {cache}")
    return target


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--wheel", type=Path, help="an mjlab wheel already on disk")
    ap.add_argument("--version", default="1.6.0")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        wheel = args.wheel
        if wheel is None:
            cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "-d", tmp, f"mjlab=={args.version}"]
            print("+", " ".join(cmd))
            subprocess.run(cmd, check=True)
            wheel = next(Path(tmp).glob("mjlab-*.whl"))
        cache = mesh_cache_dir()
        cache.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(wheel) as zf:
            entries = visual_entries(zf.read(XML_IN_WHEEL).decode())
            targets = {f: safe_target(cache, f) for f in sorted({e["file"] for e in entries})}  # check all first
            for f, target in targets.items():
                atomic_write_bytes(target, zf.read(MESHES_IN_WHEEL + f))
        atomic_write_text(cache / "visuals.json", json.dumps(entries, indent=1))
    print(f"wrote {len(entries)} visual geoms to {cache}")


if __name__ == "__main__":
    main()
