"""Unitree G1 29-DoF constants: names in Unitree order, tracking bodies, gains and the default pose.

Everything here is derived from ``assets/g1/g1.xml`` or mirrors it; ``tests/test_g1_model.py`` checks that
the two agree.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from chip import ASSETS_DIR

G1_XML: Path = ASSETS_DIR / "g1" / "g1.xml"
MESH_CACHE_ENV = "CHIP_G1_MESH_DIR"

# Unitree's 29-joint order; actuator order is identical.
JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
)
NUM_JOINTS = len(JOINT_NAMES)  # 29

# The 30 robot bodies in MuJoCo tree order (pelvis first).
BODY_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip_pitch_link",
    "left_hip_roll_link",
    "left_hip_yaw_link",
    "left_knee_link",
    "left_ankle_pitch_link",
    "left_ankle_roll_link",
    "right_hip_pitch_link",
    "right_hip_roll_link",
    "right_hip_yaw_link",
    "right_knee_link",
    "right_ankle_pitch_link",
    "right_ankle_roll_link",
    "waist_yaw_link",
    "waist_roll_link",
    "torso_link",
    "left_shoulder_pitch_link",
    "left_shoulder_roll_link",
    "left_shoulder_yaw_link",
    "left_elbow_link",
    "left_wrist_roll_link",
    "left_wrist_pitch_link",
    "left_wrist_yaw_link",
    "right_shoulder_pitch_link",
    "right_shoulder_roll_link",
    "right_shoulder_yaw_link",
    "right_elbow_link",
    "right_wrist_roll_link",
    "right_wrist_pitch_link",
    "right_wrist_yaw_link",
)

# The 14 equally weighted tracking bodies of the Stage-I reward (paper supplement).
TRACKING_BODIES: tuple[str, ...] = (
    "pelvis",
    "left_hip_roll_link",
    "left_knee_link",
    "left_ankle_roll_link",
    "right_hip_roll_link",
    "right_knee_link",
    "right_ankle_roll_link",
    "torso_link",
    "left_shoulder_roll_link",
    "left_elbow_link",
    "left_wrist_yaw_link",
    "right_shoulder_roll_link",
    "right_elbow_link",
    "right_wrist_yaw_link",
)

# Bodies whose contacts are allowed (wrists and ankles, incl. hands and feet); all others are "undesired".
ALLOWED_CONTACT_BODIES: tuple[str, ...] = tuple(b for b in BODY_NAMES if "wrist" in b or "ankle" in b)
FOOT_BODIES: tuple[str, ...] = ("left_ankle_roll_link", "right_ankle_roll_link")
HAND_SITES: tuple[str, ...] = ("left_palm", "right_palm")


# Motor classes: (armature [kg m^2], effort limit [N m]) from Unitree's rotor inertias and gear trains.
def _reflected_inertia(rotor: tuple[float, float, float], gear: tuple[float, float, float]) -> float:
    return rotor[0] * (gear[1] * gear[2]) ** 2 + rotor[1] * gear[2] ** 2 + rotor[2]


_A5020 = _reflected_inertia((0.139e-4, 0.017e-4, 0.169e-4), (1, 1 + 46 / 18, 1 + 56 / 16))
MOTOR_CLASSES: dict[str, tuple[float, float]] = {
    "m7520_14": (_reflected_inertia((0.489e-4, 0.098e-4, 0.533e-4), (1, 4.5, 1 + 48 / 22)), 88.0),
    "m7520_22": (_reflected_inertia((0.489e-4, 0.109e-4, 0.738e-4), (1, 4.5, 5)), 139.0),
    "m5020": (_A5020, 25.0),
    "m4010": (_reflected_inertia((0.068e-4, 0.0, 0.0), (1, 5, 5)), 5.0),
    "m5020x2": (2 * _A5020, 50.0),  # waist pitch/roll and ankles: two 5020s through a linkage
}
NATURAL_FREQ = 2 * math.pi * 10.0  # rad/s


def motor_class(joint_name: str) -> str:
    """Motor class of a joint (see ``MOTOR_CLASSES``)."""
    if joint_name not in JOINT_NAMES:
        raise KeyError(f"unknown G1 joint {joint_name!r}; expected one of {list(JOINT_NAMES)}")
    if any(k in joint_name for k in ("hip_pitch", "hip_yaw", "waist_yaw")):
        return "m7520_14"
    if any(k in joint_name for k in ("hip_roll", "knee")):
        return "m7520_22"
    if any(k in joint_name for k in ("wrist_pitch", "wrist_yaw")):
        return "m4010"
    if any(k in joint_name for k in ("waist_pitch", "waist_roll", "ankle")):
        return "m5020x2"
    return "m5020"


ARMATURE = np.array([MOTOR_CLASSES[motor_class(j)][0] for j in JOINT_NAMES])  # (29,)
EFFORT_LIMIT = np.array([MOTOR_CLASSES[motor_class(j)][1] for j in JOINT_NAMES])  # (29,)
KP = ARMATURE * NATURAL_FREQ**2  # (29,) = the MJCF actuators' kp; their damping kv is set in the MJCF only
# PD offset at which each motor saturates (the unit of the env's action scale, chip.envs.actions)
EFFORT_RANGE = EFFORT_LIMIT / KP  # (29,) rad

STAND_ROOT_POS = np.array([0.0, 0.0, 0.757])
STAND_ROOT_QUAT = np.array([1.0, 0.0, 0.0, 0.0])  # wxyz


def _stand_pose() -> np.ndarray:
    pose = {"hip_pitch": -0.312, "knee": 0.669, "ankle_pitch": -0.363, "elbow": 0.6, "shoulder_pitch": 0.2}
    q = np.zeros(NUM_JOINTS)
    for i, j in enumerate(JOINT_NAMES):
        for key, val in pose.items():
            if key in j:
                q[i] = val
    q[JOINT_NAMES.index("left_shoulder_roll_joint")] = 0.2
    q[JOINT_NAMES.index("right_shoulder_roll_joint")] = -0.2
    return q


DEFAULT_JOINT_POS = _stand_pose()  # (29,) the "stand" keyframe


def joint_indices(names: list[str] | tuple[str, ...]) -> np.ndarray:
    """Indices into ``JOINT_NAMES`` for ``names``; raises with the valid names listed on a typo."""
    missing = [n for n in names if n not in JOINT_NAMES]
    if missing:
        raise KeyError(f"unknown G1 joint(s) {missing}; valid names: {list(JOINT_NAMES)}")
    return np.array([JOINT_NAMES.index(n) for n in names], dtype=np.int64)


def body_indices(names: list[str] | tuple[str, ...]) -> np.ndarray:
    """Indices into ``BODY_NAMES`` for ``names``; raises with the valid names listed on a typo."""
    missing = [n for n in names if n not in BODY_NAMES]
    if missing:
        raise KeyError(f"unknown G1 body(ies) {missing}; valid names: {list(BODY_NAMES)}")
    return np.array([BODY_NAMES.index(n) for n in names], dtype=np.int64)


def load_spec() -> mujoco.MjSpec:
    """The robot alone as an ``MjSpec`` (no floor)."""
    return mujoco.MjSpec.from_file(str(G1_XML))


def load_model() -> mujoco.MjModel:
    """The robot alone, compiled (no floor); handy for kinematics (FK/IK)."""
    return load_spec().compile()
