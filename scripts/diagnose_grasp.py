#!/usr/bin/env python
"""Which robot bodies does an object clip's reference push into its object? (C MuJoCo, no policy, seconds.)

The reference frames from LEAD_IN frames before the object becomes active to its last active frame are set
kinematically, and every robot body's deepest contact with the clip's object is reported. Palms and wrists pressing
in are the grasp; knees, hips or elbows inside the object are a reference no physical robot can follow.
(A playback with the root driven along the reference and PD + gravity feed-forward on the joints was tried as a
second check and dropped: it fails on trashcan clips too, which trained policies track, so it tells nothing.)

    python scripts/diagnose_grasp.py data/corpus/box_transport/box_transport_0004.npz [more.npz ...]
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

from chip.motion.clip import MotionClip
from chip.sim.builder import WorldConfig, build_world

LEAD_IN = 60  # frames played before the object becomes active


def _set_frame(world, data: mujoco.MjData, clip: MotionClip, t: int) -> None:
    qa, oq = world.robot_joint_qpos_adr, world.object_qpos_adr[0]
    data.qpos[:3], data.qpos[3:7], data.qpos[qa] = clip.root_pos[t], clip.root_quat[t], clip.joint_pos[t]
    data.qpos[oq : oq + 3], data.qpos[oq + 3 : oq + 7] = clip.object_pos[0, t], clip.object_quat[0, t]


def penetration_by_body(world, clip: MotionClip, frames: np.ndarray) -> dict[str, float]:
    """Deepest penetration [m] of each robot body into the object over ``frames`` (bodies > 3 mm)."""
    model, data, obj = world.model, mujoco.MjData(world.model), world.object_body_ids[0]
    worst: dict[str, float] = {}
    for t in frames:
        _set_frame(world, data, clip, int(t))
        mujoco.mj_forward(model, data)
        for con in data.contact[: data.ncon]:
            b1, b2 = model.geom_bodyid[con.geom1], model.geom_bodyid[con.geom2]
            if obj in (b1, b2) and con.dist < 0:
                name = model.body(b2 if b1 == obj else b1).name
                worst[name] = max(worst.get(name, 0.0), float(-con.dist))
    return {k: round(v, 4) for k, v in sorted(worst.items()) if v > 3e-3 and k != "world"}


def diagnose(path: str) -> dict:
    clip = MotionClip.load(path)
    if not clip.object_assets:
        raise ValueError(f"{path}: clip has no object (object_assets is empty); nothing to diagnose")
    world = build_world(WorldConfig(objects=(clip.object_assets[0],)))
    active = np.nonzero(clip.object_active[0])[0]
    if active.size == 0:
        raise ValueError(f"{path}: object_active is never true; the clip never touches its object")
    t0, t1 = max(int(active[0]) - LEAD_IN, 0), int(active[-1])
    return {"clip": path, "penetration_by_body_m": penetration_by_body(world, clip, np.arange(t0, t1, 5))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("clips", nargs="+")
    for path in ap.parse_args().clips:
        print(json.dumps(diagnose(path)))


if __name__ == "__main__":
    main()
