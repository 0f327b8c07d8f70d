"""Random-but-valid synthetic clips (smooth, walking-like) for benchmarks and tests; not training data."""

from __future__ import annotations

import numpy as np

from chip.motion.clip import MotionClip
from chip.robot.g1 import DEFAULT_JOINT_POS, NUM_JOINTS, STAND_ROOT_POS


def synthetic_clips(num_clips: int, seconds: float, fps: float = 50.0, seed: int = 0) -> list[MotionClip]:
    """Random smooth walking-like clips (root drifting and turning, joints oscillating); every 2nd has a box."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fps) + 1) / fps  # (T,)
    clips = []
    for i in range(num_clips):
        speed, turn, freq = rng.uniform(0.3, 1.5), rng.uniform(-0.5, 0.5), rng.uniform(0.5, 2.0)
        yaw = turn * t
        root_pos = np.stack([speed * np.cumsum(np.cos(yaw)) / fps, speed * np.cumsum(np.sin(yaw)) / fps,
                             STAND_ROOT_POS[2] + 0.02 * np.sin(2 * np.pi * freq * t)], axis=1)  # fmt: skip
        root_quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], axis=1)
        phase = rng.uniform(0, 2 * np.pi, NUM_JOINTS)
        joint_pos = DEFAULT_JOINT_POS + 0.3 * np.sin(2 * np.pi * freq * t[:, None] + phase)
        objects = {}
        if i % 2:
            objects = dict(object_names=("box_0",), object_assets=("box",), object_pos=(root_pos + [0.4, 0, 0])[None],
                           object_quat=root_quat[None], object_active=(t > 1.0)[None])  # fmt: skip
        clips.append(MotionClip(fps=fps, root_pos=root_pos, root_quat=root_quat, joint_pos=joint_pos,
                                category="box_transport" if i % 2 else "locomotion", name=f"synthetic_{i:04d}",
                                scene_id=f"room_{i % 10:03d}" if i % 3 == 0 else "", source="synthetic",
                                **objects))  # fmt: skip
    return clips
