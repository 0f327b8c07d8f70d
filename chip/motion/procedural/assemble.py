"""Turn a planned base trajectory (+ optional hand targets) into G1 joint motion: footsteps, pelvis, IK."""

from __future__ import annotations

import numpy as np

from chip.motion.procedural.base import base_speed, moving_average
from chip.motion.procedural.footsteps import FootPlan, plan_footsteps
from chip.motion.procedural.ik import G1IK, IKTargets
from chip.robot import g1
from chip.utils.rotations_np import quat_from_yaw_pitch

STAND_Z = float(g1.STAND_ROOT_POS[2])
_SOLVER: G1IK | None = None
_J = {n: i for i, n in enumerate(g1.JOINT_NAMES)}


def solver() -> G1IK:
    """The per-process IK solver (built once)."""
    global _SOLVER
    if _SOLVER is None:
        _SOLVER = G1IK()
    return _SOLVER


def arm_swing_posture(plan: FootPlan, xy: np.ndarray, yaw: np.ndarray, amp: float = 0.6) -> np.ndarray:
    """Posture (T, 29): the stand pose with shoulders swinging against the legs (from the foot plan)."""
    c, s = np.cos(yaw), np.sin(yaw)
    rel = plan.pos[..., :2] - xy[:, None]  # (T, 2, 2)
    fwd = c[:, None] * rel[..., 0] + s[:, None] * rel[..., 1]  # (T, 2) foot x in the heading frame
    swing = np.clip(amp * (fwd[:, 0] - fwd[:, 1]), -0.35, 0.35)  # + when the left foot is ahead
    post = np.tile(g1.DEFAULT_JOINT_POS, (len(xy), 1))
    post[:, _J["left_shoulder_pitch_joint"]] += swing
    post[:, _J["right_shoulder_pitch_joint"]] -= swing
    return post


def pelvis_height(xy: np.ndarray, yaw: np.ndarray, fps: float) -> np.ndarray:
    """Default pelvis height (T,): lower when walking fast (longer reach), smoothed."""
    v, _ = base_speed(xy, yaw, fps)
    return moving_average(STAND_Z - 0.05 * np.clip(v / 1.5, 0, 1), int(0.4 * fps))


def solve_motion(
    xy: np.ndarray,
    yaw: np.ndarray,
    fps: float,
    z: np.ndarray | None = None,
    pitch: np.ndarray | None = None,
    back_shift: np.ndarray | None = None,
    hand_pos: np.ndarray | None = None,
    arm_swing: bool = True,
    posture: np.ndarray | None = None,
    swing_height: float = 0.07,
    pelvis_weight: np.ndarray | None = None,
) -> tuple[np.ndarray, FootPlan]:
    """qpos (T, 36) and the foot plan for a base path xy (T, 2), yaw (T,).

    ``z`` (T,) pelvis height, ``pitch`` (T,) pelvis forward lean, ``back_shift`` (T,) pelvis offset [m]
    backwards in the heading frame (squats), ``hand_pos`` (T, 2, 3) palm targets (None = arms by posture).
    """
    t_len = len(xy)
    plan = plan_footsteps(xy, yaw, fps, swing_height=swing_height)
    z = pelvis_height(xy, yaw, fps) if z is None else z
    pitch = np.zeros(t_len) if pitch is None else pitch
    shift = np.zeros(t_len) if back_shift is None else back_shift
    pelvis_xy = xy - shift[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], -1)
    if posture is None:
        posture = arm_swing_posture(plan, xy, yaw) if arm_swing else np.tile(g1.DEFAULT_JOINT_POS, (t_len, 1))
    foot_quat = np.stack([quat_from_yaw_pitch(plan.yaw[:, 0]), quat_from_yaw_pitch(plan.yaw[:, 1])], 1)
    targets = IKTargets(
        pelvis_pos=np.concatenate([pelvis_xy, z[:, None]], 1),
        pelvis_quat=quat_from_yaw_pitch(yaw, pitch),
        torso_quat=quat_from_yaw_pitch(yaw, 1.6 * pitch),
        foot_pos=plan.pos,
        foot_quat=foot_quat,
        posture=posture,
        hand_pos=hand_pos,
        hand_weight=None if hand_pos is None else np.ones((t_len, 2)),
        pelvis_weight=pelvis_weight,
    )
    return solver().solve(targets), plan
