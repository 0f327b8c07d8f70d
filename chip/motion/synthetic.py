"""Synthetic clips for tests and benchmarks, not training data.

``random_clips``: random-but-valid smooth walking-like clips (motion-library benchmarks). ``synthetic_clip(s)`` /
``write_synthetic_corpus``: tiny corpora (standing / slow walking G1, static objects) that exercise the whole
pipeline without the procedural corpus — kinematically simple (default joint pose, a sliding root), not
physically plausible gaits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chip.motion.categories import CATEGORY_OBJECT
from chip.motion.clip import MotionClip
from chip.robot import g1
from chip.robot.g1 import DEFAULT_JOINT_POS, NUM_JOINTS, STAND_ROOT_POS


def random_clips(num_clips: int, seconds: float, fps: float = 50.0, seed: int = 0) -> list[MotionClip]:
    """Random smooth walking-like clips (root drifting and turning, joints oscillating); every 2nd has a box."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fps) + 1) / fps  # (T,)
    clips = []
    for i in range(num_clips):
        speed, turn, freq = rng.uniform(0.3, 1.5), rng.uniform(-0.5, 0.5), rng.uniform(0.5, 2.0)
        yaw = turn * t
        root_pos = np.stack(
            [
                speed * np.cumsum(np.cos(yaw)) / fps,
                speed * np.cumsum(np.sin(yaw)) / fps,
                STAND_ROOT_POS[2] + 0.02 * np.sin(2 * np.pi * freq * t),
            ],
            axis=1,
        )
        root_quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], axis=1)
        phase = rng.uniform(0, 2 * np.pi, NUM_JOINTS)
        joint_pos = DEFAULT_JOINT_POS + 0.3 * np.sin(2 * np.pi * freq * t[:, None] + phase)
        objects = {}
        if i % 2:
            objects = dict(
                object_names=("box_0",),
                object_assets=("box",),
                object_pos=(root_pos + [0.4, 0, 0])[None],
                object_quat=root_quat[None],
                object_active=(t > 1.0)[None],
            )
        clips.append(
            MotionClip(
                fps=fps,
                root_pos=root_pos,
                root_quat=root_quat,
                joint_pos=joint_pos,
                category="box_transport" if i % 2 else "locomotion",
                name=f"synthetic_{i:04d}",
                scene_id=f"room_{i % 10:03d}" if i % 3 == 0 else "",
                source="synthetic",
                **objects,
            )
        )
    return clips


def synthetic_clip(
    category: str,
    duration_s: float = 2.0,
    speed: float = 0.0,
    yaw: float = 0.0,
    fps: float = 50.0,
    name: str = "",
    scene_id: str = "",
) -> MotionClip:
    """A clip of the G1 in its default pose, root moving at ``speed`` m/s along heading ``yaw``.

    Object categories get one object resting 0.6 m in front of the start pose, active in the second half.
    """
    t = int(round(duration_s * fps)) + 1
    s = np.arange(t) / fps
    heading = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    root_pos = g1.STAND_ROOT_POS[None] + speed * s[:, None] * heading[None]
    root_quat = np.tile([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], (t, 1))
    joint_pos = np.tile(g1.DEFAULT_JOINT_POS, (t, 1))
    kw = {}
    asset = CATEGORY_OBJECT.get(category)
    if asset is not None:
        from chip.assets.objects import get_object

        pos = np.array([0.6 * heading[0], 0.6 * heading[1], get_object(asset).rest_height])
        kw = dict(
            object_names=(asset,),
            object_assets=(asset,),
            object_pos=np.tile(pos, (1, t, 1)),
            object_quat=np.tile([1.0, 0.0, 0.0, 0.0], (1, t, 1)),
            object_active=(s >= duration_s / 2)[None],
        )
    return MotionClip(
        fps=fps,
        root_pos=root_pos,
        root_quat=root_quat,
        joint_pos=joint_pos,
        category=category,
        name=name or f"synthetic_{category}",
        scene_id=scene_id,
        source="synthetic",
        license="CC0-1.0",
        **kw,
    )


def synthetic_clips(categories: tuple[str, ...], per_category: int = 2, duration_s: float = 2.0) -> list[MotionClip]:
    """``per_category`` clips per category: alternately standing and walking at 0.3 m/s, varied headings."""
    clips = []
    for cat in categories:
        for i in range(per_category):
            clips.append(
                synthetic_clip(
                    cat,
                    duration_s,
                    speed=0.3 * (i % 2),
                    yaw=0.4 * i,
                    name=f"{cat}_{i:02d}",
                    scene_id="room_000" if cat == "scene" else "",
                )
            )
    return clips


def write_synthetic_corpus(
    root: str | Path, categories: tuple[str, ...], per_category: int = 2, duration_s: float = 2.0
) -> Path:
    """Write ``synthetic_clips`` as ``root/<category>/<name>.npz``; returns ``root``."""
    root = Path(root)
    for clip in synthetic_clips(categories, per_category, duration_s):
        clip.save(root / clip.category / f"{clip.name}.npz")
    return root
