"""Convert G1-retargeted motion files into CHIP clips (50 Hz ``.npz``).

    python scripts/import_motion.py --format FORMAT INPUT OUTPUT.npz
    python scripts/import_motion.py --format gmr in_dir/ out_dir/ --category locomotion

FORMAT is one of beyondmimic, omniretarget, gmr, unitree_csv (see ``chip.motion.importers``). A directory
INPUT converts every file of that format below it into the OUTPUT directory (same relative paths) and reports
each bad file; the exit status is 1 when any file failed, 0 otherwise. The output may not be (or overwrite)
the input; a file INPUT needs an output file path, not an existing directory. Source frame rates must lie in
[2.5, 1000] Hz and the 50 Hz clip must have at least 2 frames; ``--object-asset`` / ``--scene-id`` are checked
against the registered assets and rooms. A beyondmimic file's ``body_pos_w`` is checked against FK of its
joints: by ``body_names`` when the file has them, else its columns must match the MuJoCo or the PhysX/IsaacLab
body order (a file in neither is refused: save ``body_names``). GMR pickles may hold only numeric arrays and
plain values. ``--source`` / ``--license`` are stored in each clip (its provenance).
"""

from __future__ import annotations

import argparse
import sys

from chip.motion.categories import CATEGORIES
from chip.motion.clip import MotionFormatError
from chip.motion.importers import FORMATS, JOINT_ORDERS, ClipMeta, import_path


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("input", help="motion file or directory")
    p.add_argument("output", help="output .npz (file input) or directory (directory input)")
    p.add_argument("--category", default="locomotion", choices=CATEGORIES)
    p.add_argument("--object-asset", action="append", default=[], help="asset id per object track, in order")
    p.add_argument("--scene-id", default="")
    p.add_argument("--text", default="")
    p.add_argument("--source", default="", help="dataset the motion comes from")
    p.add_argument("--license", default="")
    p.add_argument("--name", default="", help="clip name (single file only; default: file stem)")
    p.add_argument(
        "--joint-order",
        default="unitree",
        choices=sorted(JOINT_ORDERS),
        help="joint column order of files that do not name their joints",
    )
    p.add_argument("--fps", type=float, default=None, help="source frame rate when the file lacks or misstates it")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    meta = ClipMeta(
        category=a.category,
        object_assets=tuple(a.object_asset),
        scene_id=a.scene_id,
        text=a.text,
        source=a.source or a.format,
        license=a.license,
        name=a.name,
        fps=a.fps,
        joint_order=a.joint_order,
    )
    try:
        written, failed = import_path(a.input, a.output, a.format, meta)
    except (MotionFormatError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for msg in failed.values():
        print(f"FAILED {msg}", file=sys.stderr)
    print(f"converted {len(written)} clip(s) to {a.output}; {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
