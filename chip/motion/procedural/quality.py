"""Per-clip quality checks, computed with C MuJoCo on CHIP's G1 (+ floor, scene boxes, objects).

Checks (thresholds in ``LIMITS``): stance-foot slip, robot/object penetration into floor and scene,
robot bodies other than the grasping wrists/hands inside an object (legs or forearms through a box cannot be
followed by a physical robot), joint limits, balance (COM over the support polygon when both feet are planted and the
robot is still),
and hands on the object whenever it moves (both hands while it is lifted off the floor).
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial import ConvexHull

from chip.assets.objects import ObjectAsset, get_object
from chip.assets.primitives import quat_to_mat, union_sdf
from chip.assets.scenes import SceneLayout, get_scene
from chip.motion.clip import MotionClip
from chip.motion.procedural.footsteps import FOOT_Z
from chip.motion.procedural.world import build_world_spec, set_frame
from chip.robot import g1

LIMITS = {
    "foot_slip_max": 0.02,  # m, horizontal drift of a foot during one floor contact
    "floor_penetration_max": 0.02,  # m
    "scene_penetration_max": 0.02,  # m
    "object_penetration_max": 0.02,  # m, object into floor/scene
    "joint_limit_violation_max": 1e-3,  # rad
    "balance_static_min_frac": 0.95,  # fraction of still double-support frames with the COM over the feet
    "hand_object_dist_max": 0.07,  # m, palm site to the object surface while the object moves
    "body_object_penetration_max": 0.005,  # m, any robot body but the wrists/hands (they grasp) into an object
}
GRASP_BODIES = ("left_wrist_pitch_link", "left_wrist_yaw_link", "right_wrist_pitch_link", "right_wrist_yaw_link")
CONTACT_HEIGHT = 0.01  # foot site above its stance height below which the foot counts as on the floor
BALANCE_MARGIN = 0.02  # m the COM may lie outside the support polygon
SOLE = np.array([[x, y, -0.035] for x in (-0.06, 0.135) for y in (-0.032, 0.032)])  # ankle_roll frame corners


def _geom_classes(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) 0 robot, 1 floor, 2 scene, 3 object, -1 other."""
    cls = np.full(model.ngeom, -1)
    robot_bodies = set(range(1, 1 + len(g1.BODY_NAMES)))
    for i in range(model.ngeom):
        name = model.geom(i).name
        body = int(model.geom_bodyid[i])
        if name == "floor":
            cls[i] = 1
        elif name.startswith("scene_box"):
            cls[i] = 2
        elif model.body(body).name.startswith("obj"):
            cls[i] = 3
        elif body in robot_bodies and model.geom_contype[i]:
            cls[i] = 0
    return cls


def _contact_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index pairs of the True runs of a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def foot_slip(foot_pos: np.ndarray) -> tuple[float, np.ndarray]:
    """Max horizontal drift [m] of a foot within its floor contacts, and the contact mask (T,), from (T, 3)."""
    contact = foot_pos[:, 2] - FOOT_Z < CONTACT_HEIGHT
    worst = 0.0
    for a, b in _contact_runs(contact):
        drift = np.linalg.norm(foot_pos[a:b, :2] - foot_pos[a, :2], axis=1).max()
        worst = max(worst, float(drift))
    return worst, contact


def _inside_hull(points: np.ndarray, p: np.ndarray) -> float:
    """Signed distance-like value of p (2,) to the convex hull of points (N, 2): <= 0 inside."""
    hull = ConvexHull(points)
    return float(np.max(hull.equations[:, :2] @ p + hull.equations[:, 2]))


def check_clip_quality(clip: MotionClip, scene: SceneLayout | None = None, object: ObjectAsset | None = None) -> dict:
    """Quality metrics and verdict for one clip: a dict of the ``LIMITS`` metrics, ``passed`` and ``failures``.

    ``scene`` defaults to ``get_scene(clip.scene_id)`` when the clip names one; ``object`` overrides the
    asset of the clip's first object (others use their registered assets).
    """
    if scene is None and clip.scene_id:
        scene = get_scene(clip.scene_id)
    assets = [get_object(a) for a in clip.object_assets]
    if object is not None and assets:
        assets[0] = object
    model = build_world_spec(scene, tuple(assets)).compile()
    data = mujoco.MjData(model)
    cls = _geom_classes(model)
    qpos = clip.qpos()
    t_len = clip.num_frames
    feet = np.zeros((t_len, 2, 3))
    sole = np.zeros((t_len, 2, 4, 2))
    com = np.zeros((t_len, 3))
    hands = np.zeros((t_len, 2, 3))
    pen = {(0, 1): 0.0, (0, 2): 0.0, (3, 1): 0.0, (3, 2): 0.0, (0, 3): 0.0}
    foot_ids = [model.site(s).id for s in ("left_foot", "right_foot")]
    ankle_ids = [model.body(b).id for b in g1.FOOT_BODIES]
    hand_ids = [model.site(s).id for s in g1.HAND_SITES]
    grasp_geom = np.isin(model.geom_bodyid, [model.body(b).id for b in GRASP_BODIES])  # (ngeom,)
    body_obj_pen = 0.0
    for t in range(t_len):
        set_frame(model, data, qpos[t], clip.object_pos[:, t], clip.object_quat[:, t])
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_collision(model, data)
        feet[t] = data.site_xpos[foot_ids]
        hands[t] = data.site_xpos[hand_ids]
        com[t] = data.subtree_com[1]
        for k, b in enumerate(ankle_ids):
            sole[t, k] = (data.xpos[b] + SOLE @ data.xmat[b].reshape(3, 3).T)[:, :2]
        for c in data.contact[: data.ncon]:
            a, b = sorted((cls[c.geom1], cls[c.geom2]))
            key = (a, b) if (a, b) in pen else (b, a)
            if key in pen and c.dist < 0:
                pen[key] = max(pen[key], float(-c.dist))
                if key == (0, 3) and not (grasp_geom[c.geom1] or grasp_geom[c.geom2]):
                    body_obj_pen = max(body_obj_pen, float(-c.dist))
    m = {}
    slips, contacts = zip(*(foot_slip(feet[:, k]) for k in range(2)))
    m["foot_slip_max"] = max(slips)
    m["floor_penetration_max"] = pen[(0, 1)]
    m["scene_penetration_max"] = pen[(0, 2)]
    m["object_penetration_max"] = max(pen[(3, 1)], pen[(3, 2)])
    m["robot_object_penetration_max"] = pen[(0, 3)]  # reported only: grasps press into the object
    m["body_object_penetration_max"] = body_obj_pen
    q = clip.joint_pos
    q_n = q.shape[1]
    lo, hi = model.jnt_range[1 : 1 + q_n, 0], model.jnt_range[1 : 1 + q_n, 1]  # robot hinges only
    m["joint_limit_violation_max"] = float(np.maximum(np.maximum(lo - q, q - hi), 0.0).max())
    m.update(_balance(com, sole, np.stack(contacts, 1), feet, clip.fps))
    m["hand_object_dist_max"] = _hand_object(clip, assets, hands)
    failures = [k for k, lim in LIMITS.items() if k in m and not k.endswith("min_frac") and m[k] > lim]
    if m["balance_static_frac"] < LIMITS["balance_static_min_frac"]:
        failures.append("balance_static_frac")
    m["passed"] = not failures
    m["failures"] = failures
    return m


def _balance(com, sole, contact, feet, fps) -> dict:
    """Fractions of double-support frames (all / still ones) with the COM over the support polygon."""
    both = contact.all(axis=1)
    com_speed = np.linalg.norm(np.gradient(com[:, :2], axis=0), axis=1) * fps
    feet_speed = np.linalg.norm(np.gradient(feet[..., :2], axis=0), axis=2).max(axis=1) * fps
    still = both & (com_speed < 0.15) & (feet_speed < 0.05)
    inside = np.zeros(len(com), bool)
    for t in np.nonzero(both)[0]:
        inside[t] = _inside_hull(sole[t].reshape(-1, 2), com[t, :2]) <= BALANCE_MARGIN
    frac = lambda m: float(inside[m].mean()) if m.any() else 1.0  # noqa: E731
    return {"balance_double_support_frac": frac(both), "balance_static_frac": frac(still)}


def _hand_object(clip: MotionClip, assets: list, hands: np.ndarray) -> float:
    """Worst (over moving frames) palm-to-surface distance: nearest hand, or both hands while lifted."""
    worst = 0.0
    for i, asset in enumerate(assets):
        pos, quat = clip.object_pos[i], clip.object_quat[i]  # (T, 3), (T, 4)
        rot = quat_to_mat(quat)  # (T, 3, 3)
        lin = np.linalg.norm(np.gradient(pos, axis=0), axis=1) * clip.fps
        ang = np.linalg.norm(np.gradient(quat, axis=0), axis=1) * 2 * clip.fps
        moving = ((lin > 0.02) | (ang > 0.05)) & clip.object_active[i]
        lifted = pos[:, 2] > asset.rest_height + 0.02
        for t in np.nonzero(moving)[0]:
            local = (hands[t] - pos[t]) @ rot[t]  # (2, 3)
            d = union_sdf(asset.primitives, local)
            worst = max(worst, float(d.max() if lifted[t] else d.min()))
    return worst
