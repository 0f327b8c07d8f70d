"""The six procedural motion groups: each ``gen_*(rng)`` returns one ``MotionClip`` (50 fps, deterministic).

locomotion: random walk / turn / side-step / start-stop command sequences at 0.3-1.5 m/s.
scene: walks between free spots of a furnished room through its narrow gap, turning sideways there.
box_transport, plasticbox: approach, squat, lift, carry, place, step back.
trashcan: push or drag; largetable: push; woodchair: push or pull (hands on the rim / edge / backrest).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from chip.assets.objects import get_object
from chip.assets.scenes import SCENE_IDS_TRAIN, get_scene
from chip.motion.categories import CATEGORIES, CATEGORY_OBJECT, OBJECT_CATEGORY
from chip.motion.clip import MotionClip
from chip.motion.procedural import base
from chip.motion.procedural.assemble import STAND_Z, solve_motion
from chip.motion.procedural.planning import plan_path, sideways_offsets

FPS = 50.0
SOURCE = "chip-procedural"
LICENSE = "Apache-2.0"
NATURAL_HAND = np.array([[0.16, 0.227, 0.70], [0.16, -0.227, 0.70]])  # palms in the heading frame, standing


def _clip(qpos: np.ndarray, category: str, text: str, **kw) -> MotionClip:
    return MotionClip(
        fps=FPS,
        root_pos=qpos[:, :3],
        root_quat=qpos[:, 3:7],
        joint_pos=qpos[:, 7:],
        category=category,
        text=text,
        source=SOURCE,
        license=LICENSE,
        **kw,
    )


# ---------------------------------------------------------------- locomotion
def locomotion_commands(rng: np.random.Generator, duration: float) -> tuple[list, list[str]]:
    """Random (duration, vx, vy, wz) segments starting and ending at rest, with their descriptions."""
    cmds, words, total = [(1.0, 0.0, 0.0, 0.0)], [], 1.0
    while total < duration - 2.0:
        kind = rng.choice(["walk", "walk_turn", "turn", "side", "back", "stop"], p=[0.3, 0.2, 0.15, 0.15, 0.1, 0.1])
        d = float(rng.uniform(2.0, 4.0))
        if kind == "walk":
            c = (d, rng.uniform(0.3, 1.5), 0.0, 0.0)
        elif kind == "walk_turn":
            c = (d, rng.uniform(0.3, 1.0), 0.0, rng.choice([-1, 1]) * rng.uniform(0.3, 0.7))
        elif kind == "turn":
            c = (d * 0.6, 0.0, 0.0, rng.choice([-1, 1]) * rng.uniform(0.5, 1.0))
        elif kind == "side":
            c = (d, 0.0, rng.choice([-1, 1]) * rng.uniform(0.15, 0.3), 0.0)
        elif kind == "back":
            c = (d * 0.7, -rng.uniform(0.2, 0.4), 0.0, 0.0)
        else:
            c = (rng.uniform(0.8, 1.5), 0.0, 0.0, 0.0)
        cmds.append(tuple(float(x) for x in c))
        words.append(str(kind))
        total += c[0]
    cmds.append((1.5, 0.0, 0.0, 0.0))
    return cmds, words


def gen_locomotion(rng: np.random.Generator, duration: float = 60.0) -> MotionClip:
    cmds, words = locomotion_commands(rng, duration)
    xy, yaw = base.integrate_commands(cmds, FPS, yaw0=float(rng.uniform(-np.pi, np.pi)))
    qpos, _ = solve_motion(xy, yaw, FPS)
    speeds = [c[1] for c in cmds if c[1] > 0]
    text = "the robot " + ", then ".join(w.replace("_", " and ") for w in words)
    text += f" (peak {max(speeds, default=0):.1f} m/s)"
    return _clip(qpos, "locomotion", text)


# ---------------------------------------------------------------- scene
def _side_of(gap: np.ndarray, p: np.ndarray) -> float:
    return float(np.sign((p - gap[:2]) @ gap[3:5]))


def gen_scene(rng: np.random.Generator, scene_ids: tuple[str, ...] = SCENE_IDS_TRAIN, legs: int = 2) -> MotionClip:
    """Walk between free spots of a room, crossing its partition gap on every leg."""
    scene = get_scene(str(rng.choice(scene_ids)))
    gap = scene.gaps[0]
    pts = scene.spawn_points(400, seed=int(rng.integers(1 << 30)))
    sides = np.array([_side_of(gap, p) for p in pts])
    far = np.abs((pts - gap[:2]) @ gap[3:5]) > 0.8
    waypoints = [pts[rng.choice(np.nonzero(far & (sides == 1))[0])]]
    for leg in range(legs):
        want = -1 if leg % 2 == 0 else 1
        waypoints.append(pts[rng.choice(np.nonzero(far & (sides == want))[0])])
    speed = float(rng.uniform(0.4, 1.0))
    yaw0 = float(rng.uniform(-np.pi, np.pi))
    segs = [base.stand(waypoints[0], yaw0, 1.0, FPS)]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        path = plan_path(scene, a, b)
        if path is None:
            raise RuntimeError(f"{scene.scene_id}: no collision-free path {a} -> {b}")
        offset = sideways_offsets(scene, path, float(rng.choice([-1, 1])))
        xy, yaw = base.follow_path(path, FPS, speed, offset)
        segs.append(base.turn_in_place(a, segs[-1][1][-1], yaw[0], FPS))
        segs.append((xy, yaw))
        segs.append(base.stand(b, yaw[-1], float(rng.uniform(0.5, 1.2)), FPS))
    xy, yaw = base.concat(*segs)
    qpos, _ = solve_motion(xy, yaw, FPS)
    text = f"the robot walks through {scene.scene_id}, turning sideways through a {gap[2]:.2f} m gap"
    return _clip(qpos, "scene", text, scene_id=scene.scene_id)


# ---------------------------------------------------------------- objects
@dataclass(frozen=True)
class Interaction:
    """How the robot handles one object (object frame: the robot comes from -x)."""

    asset: str
    grasp: tuple  # (2, 3) palm targets in the object frame, left then right
    standoff: float  # pelvis distance behind the object origin at the grasp [m]
    grasp_z: float  # pelvis height while grasping
    grasp_pitch: float  # pelvis lean while grasping
    lift: bool  # lifted and carried (else slid along the floor)
    carry: tuple = (0.0, 0.0)  # object origin in the heading frame while carried: (x, z)
    speeds: tuple = (0.3, 0.6)


INTERACTIONS = {
    # lifted objects: palms on the side faces near the rear edge and the pelvis far enough back that only the
    # wrists/hands enter the object (scripts/diagnose_grasp.py; the quality check enforces it). The earlier
    # grasp (palms at the side centres, standoff 0.46 / 0.56) put knees, hips and forearms 1-3 cm inside.
    "box": Interaction("box", ((-0.12, 0.225, 0.15), (-0.12, -0.225, 0.15)), 0.52, 0.5, 0.6, True, (0.36, 0.86)),
    "plasticbox": Interaction(
        "plasticbox", ((-0.2, 0.215, 0.12), (-0.2, -0.215, 0.12)), 0.62, 0.45, 0.7, True, (0.42, 0.86)
    ),
    "trashcan": Interaction("trashcan", ((-0.19, 0.1, 0.2), (-0.19, -0.1, 0.2)), 0.52, 0.68, 0.5, False),
    "largetable": Interaction("largetable", ((-0.62, 0.25, 0.35), (-0.62, -0.25, 0.35)), 0.93, 0.74, 0.1, False),
    "woodchair": Interaction("woodchair", ((-0.23, 0.16, 0.44), (-0.23, -0.16, 0.44)), 0.52, 0.74, 0.1, False),
}


def _pose_world(bxy, byaw, local_xyz, local_yaw=0.0):
    """World position (T, 3) and yaw (T,) of a pose given in the heading frame of base poses (T,)."""
    c, s = np.cos(byaw), np.sin(byaw)
    lx, lz = local_xyz[..., 0], local_xyz[..., 2]
    ly = local_xyz[..., 1]
    pos = np.stack([bxy[:, 0] + c * lx - s * ly, bxy[:, 1] + s * lx + c * ly, np.broadcast_to(lz, c.shape)], -1)
    return pos, byaw + local_yaw


def _timeline(rng, it: Interaction, asset) -> dict:
    """Per-frame base path and phase signals for approach, grasp, (lift), move, (place), release, retreat."""
    grasp_xy = rng.uniform(-1.0, 1.0, size=2)
    grasp_yaw = float(rng.uniform(-np.pi, np.pi))
    dist, ang = rng.uniform(1.2, 2.5), grasp_yaw + np.pi + rng.uniform(-1.4, 1.4)  # come from behind
    start = grasp_xy + dist * np.array([np.cos(ang), np.sin(ang)])
    yaw0 = float(rng.uniform(-np.pi, np.pi))
    approach_yaw = float(np.arctan2(*(grasp_xy - start)[::-1]))
    v_walk = float(rng.uniform(0.4, 0.8))
    phases = [("stand", base.stand(start, yaw0, 0.6, FPS))]
    phases.append(("approach", base.turn_in_place(start, yaw0, approach_yaw, FPS)))
    phases.append(("approach", base.follow_path(np.stack([start, grasp_xy]), FPS, v_walk)))
    phases.append(("approach", base.turn_in_place(grasp_xy, approach_yaw, grasp_yaw, FPS)))
    phases.append(("reach", base.stand(grasp_xy, grasp_yaw, 1.0, FPS)))
    if it.lift:
        phases.append(("lift", base.stand(grasp_xy, grasp_yaw, 1.0, FPS)))
    backwards = (not it.lift) and it.asset in ("trashcan", "woodchair") and rng.uniform() < 0.5
    length, bend = rng.uniform(1.2, 2.5), rng.uniform(-0.9, 0.9)
    heading = grasp_yaw + (np.pi if backwards else 0.0)
    mid = grasp_xy + 0.5 * length * np.array([np.cos(heading), np.sin(heading)])
    end = mid + 0.5 * length * np.array([np.cos(heading + bend), np.sin(heading + bend)])
    speed = float(rng.uniform(*it.speeds)) * (0.6 if backwards else 1.0)
    move = base.follow_path(np.stack([grasp_xy, mid, end]), FPS, speed, np.pi if backwards else 0.0)
    phases.append(("move", move))
    end_yaw = float(move[1][-1])
    phases.append(("settle", base.stand(end, end_yaw, 0.4, FPS)))
    if it.lift:
        phases.append(("place", base.stand(end, end_yaw, 1.0, FPS)))
    phases.append(("release", base.stand(end, end_yaw, 0.8, FPS)))
    back_to = end - 0.4 * np.array([np.cos(end_yaw), np.sin(end_yaw)])
    retreat = base.follow_path(np.stack([end, back_to]), FPS, 0.3, np.pi)
    phases.append(("retreat", retreat))
    phases.append(("stand", base.stand(back_to, float(retreat[1][-1]), 0.8, FPS)))
    labels = np.concatenate([[name] * len(seg[0]) for name, seg in phases])
    xy, yaw = np.concatenate([s[0] for _, s in phases]), np.concatenate([np.asarray(s[1]) for _, s in phases])
    yaw = np.unwrap(yaw)
    return {"xy": xy, "yaw": yaw, "labels": labels, "backwards": backwards}


def _ramp(labels: np.ndarray, name: str) -> np.ndarray:
    """(T,) 0 before phase ``name``, smooth 0 -> 1 across it, 1 after."""
    idx = np.nonzero(labels == name)[0]
    out = np.zeros(len(labels))
    if len(idx) == 0:
        return out
    out[idx] = base.smoothstep(np.linspace(0, 1, len(idx)))
    out[idx[-1] + 1 :] = 1.0
    return out


def gen_object(rng: np.random.Generator, asset_id: str) -> MotionClip:
    """One interaction clip with object ``asset_id`` (category = asset id, 'box' -> box_transport)."""
    it, asset = INTERACTIONS[asset_id], get_object(asset_id)
    tl = _timeline(rng, it, asset)
    xy, yaw, lab = tl["xy"], tl["yaw"], tl["labels"]
    t_len = len(xy)
    reach = _ramp(lab, "reach") - _ramp(lab, "release")  # hands: natural -> grasp -> natural
    lift = _ramp(lab, "lift") - _ramp(lab, "place") if it.lift else np.zeros(t_len)
    attached = (reach > 0.999) & np.isin(lab, ["lift", "move", "settle", "place"])
    # object pose in the heading frame at the grasp, and while carried
    g = int(np.nonzero(lab == "reach")[0][-1])
    rest_local = np.array([it.standoff, 0.0, asset.rest_height])
    carry_local = np.array([it.carry[0], 0.0, it.carry[1]]) if it.lift else rest_local
    local = (1 - lift)[:, None] * rest_local + lift[:, None] * carry_local  # (T, 3)
    moving_pos, moving_yaw = _pose_world(xy, yaw, local)
    obj_pos, obj_yaw = np.zeros((t_len, 3)), np.zeros(t_len)
    obj_pos[: g + 1], obj_yaw[: g + 1] = moving_pos[g], moving_yaw[g]
    last = g
    for t in range(g + 1, t_len):
        if attached[t]:
            obj_pos[t], obj_yaw[t], last = moving_pos[t], moving_yaw[t], t
        else:
            obj_pos[t], obj_yaw[t] = moving_pos[last], moving_yaw[last]
    # hand targets: natural pose (heading frame) blended into the grasp points (object frame)
    grasp = np.array(it.grasp)  # (2, 3)
    hands = np.zeros((t_len, 2, 3))
    for k in range(2):
        nat, _ = _pose_world(xy, yaw, NATURAL_HAND[k])
        c, s = np.cos(obj_yaw), np.sin(obj_yaw)
        gp = obj_pos + np.stack(
            [c * grasp[k, 0] - s * grasp[k, 1], s * grasp[k, 0] + c * grasp[k, 1], np.full(t_len, grasp[k, 2])], -1
        )
        hands[:, k] = (1 - reach)[:, None] * nat + reach[:, None] * gp
    squat = reach * (1 - lift) if it.lift else reach
    z = STAND_Z + squat * (it.grasp_z - STAND_Z) - (lift * 0.02 if it.lift else 0.0)
    pitch = squat * it.grasp_pitch
    back_shift = squat * np.clip((STAND_Z - it.grasp_z) * 0.35, 0, 0.12)
    z, pitch, back_shift = (base.moving_average(a, 9) for a in (z, pitch, back_shift))
    qpos, _ = solve_motion(
        xy,
        yaw,
        FPS,
        z=z,
        pitch=pitch,
        back_shift=back_shift,
        hand_pos=hands,
        swing_height=0.06,
        pelvis_weight=1.0 - 0.8 * squat,
    )
    obj_quat = np.stack([np.cos(obj_yaw / 2), 0 * obj_yaw, 0 * obj_yaw, np.sin(obj_yaw / 2)], -1)
    category = OBJECT_CATEGORY[asset_id]
    verb = "lifts, carries and places" if it.lift else ("drags" if tl["backwards"] else "pushes")
    return _clip(
        qpos,
        category,
        f"the robot walks to the {asset_id}, {verb} it",
        object_names=(asset_id,),
        object_assets=(asset_id,),
        object_pos=obj_pos[None],
        object_quat=obj_quat[None],
        object_active=((reach > 0.99) | attached)[None],
    )


# one generator per category, in table order; object categories share ``gen_object`` with their table asset
_NO_OBJECT = {"locomotion": gen_locomotion, "scene": gen_scene}
GENERATORS = {c: _NO_OBJECT.get(c) or functools.partial(gen_object, asset_id=CATEGORY_OBJECT[c]) for c in CATEGORIES}
