"""A plain C-MuJoCo world for checking and rendering clips: robot + floor + scene boxes + objects.

Not the batched sim builder: objects are free bodies whose poses are written from the clip (not mocap
bodies: MuJoCo skips collisions between static/mocap bodies and the world, which would hide object-floor
penetration), scene boxes are static geoms. Contact bits follow the project convention (1 robot, 2 floor,
4 scene, 8 objects).
"""

from __future__ import annotations

import mujoco
import numpy as np

from chip.assets.objects import get_object
from chip.assets.scenes import SceneLayout
from chip.robot import g1

ROBOT, FLOOR, SCENE, OBJECT = 1, 2, 4, 8


def build_world_spec(
    scene: SceneLayout | None = None, object_assets: tuple = (), visual: bool = False
) -> mujoco.MjSpec:
    """MjSpec with the G1, a floor plane, the scene's boxes and one free body per object (``obj{i}``).

    ``object_assets``: asset ids or ``ObjectAsset`` instances.
    """
    spec = g1.load_spec()
    wb = spec.worldbody
    floor = wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 0.1], rgba=[0.8, 0.8, 0.8, 1])
    floor.contype, floor.conaffinity = FLOOR, ROBOT | OBJECT
    if scene is not None:
        for k in range(scene.num_boxes):
            yaw = scene.box_yaw[k]
            g = wb.add_geom(
                name=f"scene_box{k}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=scene.box_half[k].tolist(),
                pos=scene.box_pos[k].tolist(),
                quat=[np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)],
                rgba=[0.55, 0.5, 0.45, 1.0] if scene.box_kind[k] in ("wall", "partition") else [0.45, 0.6, 0.7, 1.0],
            )
            g.contype, g.conaffinity = SCENE, ROBOT | OBJECT
    for i, asset in enumerate(object_assets):
        asset = get_object(asset) if isinstance(asset, str) else asset
        body = wb.add_body(name=f"obj{i}")
        body.add_freejoint(name=f"obj{i}_free")
        for g in asset.add_to_body(spec, body, f"obj{i}_", visual=visual):
            g.contype, g.conaffinity = OBJECT, ROBOT | FLOOR | SCENE
    if visual:
        spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
        spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
        wb.add_light(pos=[0, 0, 4.0], dir=[0, 0, -1], diffuse=[0.4, 0.4, 0.4])
    return spec


def set_frame(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, obj_pos=None, obj_quat=None) -> None:
    """Write robot qpos (36,) and object poses (O, 3)/(O, 4) into ``data`` (no kinematics run)."""
    n = len(qpos)
    data.qpos[:n] = qpos
    if obj_pos is not None:
        for i in range(len(obj_pos)):
            data.qpos[n + 7 * i : n + 7 * i + 3] = obj_pos[i]
            data.qpos[n + 7 * i + 3 : n + 7 * i + 7] = obj_quat[i]
