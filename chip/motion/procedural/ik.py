"""Whole-body IK for the G1 with mink: per-frame task-space targets -> qpos (T, 36), warm-started.

Tasks: both foot sites (position + flat orientation, stiff), pelvis pose, torso orientation (soft), both
palm sites (position, per-frame weight, 0 = off) and a posture task; joint limits as a QP constraint.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import numpy as np

from chip.robot import g1

FOOT_SITES = ("left_foot", "right_foot")


@dataclass
class IKTargets:
    """Per-frame targets (T frames); quaternions wxyz."""

    pelvis_pos: np.ndarray  # (T, 3)
    pelvis_quat: np.ndarray  # (T, 4)
    torso_quat: np.ndarray  # (T, 4)
    foot_pos: np.ndarray  # (T, 2, 3) left, right
    foot_quat: np.ndarray  # (T, 2, 4)
    posture: np.ndarray  # (T, 29)
    hand_pos: np.ndarray | None = None  # (T, 2, 3)
    hand_weight: np.ndarray | None = None  # (T, 2) in [0, 1]
    pelvis_weight: np.ndarray | None = None  # (T,) scales the pelvis position cost (1 default)


class G1IK:
    """Reusable IK solver (one mink configuration and task set per process)."""

    def __init__(self, iters: int = 2, foot_cost: float = 200.0, hand_cost: float = 30.0):
        self.model = g1.load_model()
        self.conf = mink.Configuration(self.model)
        self.iters, self.max_iters = iters, 3 * iters
        self.hand_cost = hand_cost
        self.feet = [mink.FrameTask(s, "site", position_cost=foot_cost, orientation_cost=40.0) for s in FOOT_SITES]
        self.pelvis = mink.FrameTask("pelvis", "body", position_cost=30.0, orientation_cost=10.0)
        self.torso = mink.FrameTask("torso_link", "body", position_cost=0.0, orientation_cost=2.0)
        self.hands = [mink.FrameTask(s, "site", position_cost=hand_cost, orientation_cost=0.0) for s in g1.HAND_SITES]
        self.posture = mink.PostureTask(self.model, cost=0.3)
        self.limits = [mink.ConfigurationLimit(self.model, gain=0.95)]

    @staticmethod
    def _se3(pos: np.ndarray, quat: np.ndarray) -> mink.SE3:
        return mink.SE3.from_rotation_and_translation(mink.SO3(np.asarray(quat, float)), np.asarray(pos, float))

    def solve(self, tg: IKTargets, q0: np.ndarray | None = None) -> np.ndarray:
        """qpos (T, 36) for the targets; frame 0 starts from ``q0`` or the stand pose at the pelvis target."""
        t_len = len(tg.pelvis_pos)
        q = np.zeros(self.model.nq)
        if q0 is None:
            q[:3], q[3:7], q[7:] = tg.pelvis_pos[0], tg.pelvis_quat[0], g1.DEFAULT_JOINT_POS
        else:
            q[:] = q0
        self.conf.update(q)
        out = np.zeros((t_len, self.model.nq))
        for t in range(t_len):
            tasks = self._set_targets(tg, t)
            for it in range(self.max_iters if t else 4 * self.max_iters):
                vel = mink.solve_ik(self.conf, tasks, 1.0, "daqp", damping=1e-3, limits=self.limits)
                self.conf.integrate_inplace(vel, 1.0)
                if it + 1 >= self.iters and self._foot_error(tg, t) < 2e-3:
                    break
            out[t] = self.conf.q
        return out

    def _foot_error(self, tg: IKTargets, t: int) -> float:
        """Largest foot-site position error [m] of the current configuration at frame t."""
        data = self.conf.data
        return max(float(np.linalg.norm(data.site(s).xpos - tg.foot_pos[t, k])) for k, s in enumerate(FOOT_SITES))

    def _set_targets(self, tg: IKTargets, t: int) -> list:
        for k in range(2):
            self.feet[k].set_target(self._se3(tg.foot_pos[t, k], tg.foot_quat[t, k]))
        self.pelvis.set_target(self._se3(tg.pelvis_pos[t], tg.pelvis_quat[t]))
        pw = 1.0 if tg.pelvis_weight is None else float(tg.pelvis_weight[t])
        self.pelvis.set_position_cost(30.0 * pw)
        self.torso.set_target(self._se3(np.zeros(3), tg.torso_quat[t]))
        q = self.conf.q.copy()
        q[7:] = tg.posture[t]
        self.posture.set_target(q)
        tasks = [*self.feet, self.pelvis, self.torso, self.posture]
        if tg.hand_pos is not None:
            for k in range(2):
                w = float(tg.hand_weight[t, k])
                if w > 0:
                    self.hands[k].set_target(self._se3(tg.hand_pos[t, k], np.array([1.0, 0, 0, 0])))
                    self.hands[k].set_position_cost(self.hand_cost * w)
                    tasks.append(self.hands[k])
        return tasks
