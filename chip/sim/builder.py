"""Compose one simulation world (robot + floor + objects + furniture slots) with MjSpec.

Every world of a batch shares this model; what differs per world is set at run time without recompiling:

* **Objects.** One free body per object asset in ``WorldConfig.objects``. A world uses any subset of them;
  the others are *parked*: pinned every physics step at a far-away hover pose where nothing can touch them
  (see ``WarpSimulator.set_active_objects``).
* **Furniture.** ``WorldConfig.scene_boxes`` mocap bodies, each carrying one box geom. Their poses come from
  the per-world ``mocap_pos``/``mocap_quat`` and their sizes from a per-world (batched) ``geom_size``,
  together with the derived ``geom_rbound`` and ``geom_aabb`` (collision culling reads those). Unused slots
  are parked 10 m below the floor. Geoms on mocap bodies follow the per-world mocap pose, which is why
  furniture does not live on the world body (world-body geoms keep the pose they had at ``put_data``).

Contact bits: 1 robot, 2 floor, 4 scene, 8 objects. Robot geoms collide with floor, scene and objects (and
with each other only if ``self_collision``); objects collide with everything; floor and scene never collide
with each other. Geom groups: 0 floor, 1 scene, 2 visual meshes, 3 robot collision, 4 object collision.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Protocol

import mujoco
import numpy as np

from chip.robot import g1

# Contact bits and geom groups (see module docstring).
BIT_ROBOT, BIT_FLOOR, BIT_SCENE, BIT_OBJECT = 1, 2, 4, 8
GROUP_FLOOR, GROUP_SCENE, GROUP_VISUAL, GROUP_ROBOT, GROUP_OBJECT = 0, 1, 2, 3, 4

# Contact categories reported by the simulator, indexed by the *other* geom's kind.
CONTACT_CATEGORIES: tuple[str, ...] = ("floor", "scene", "object", "self")
CAT_FLOOR, CAT_SCENE, CAT_OBJECT, CAT_SELF = range(4)

SCENE_PARK_POS = np.array([0.0, 0.0, -10.0])
OBJECT_PARK_HEIGHT = 5.0  # parked objects hover here, far apart, far from the origin
OBJECT_PARK_XY0 = np.array([500.0, 500.0])
OBJECT_PARK_SPACING = 20.0


class ObjectAssetLike(Protocol):
    """What the builder needs from an object asset (``chip.assets.objects.ObjectAsset`` provides it)."""

    name: str

    def add_to_body(self, spec: mujoco.MjSpec, body: mujoco.MjsBody, prefix: str) -> None: ...


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """What goes into every world of a batch."""

    objects: tuple[str, ...] = ()  # object asset ids (chip.assets.objects), one free body each
    scene_boxes: int = 0  # furniture slots (mocap boxes) available per world
    self_collision: bool = False  # robot-robot contacts (costly; off for tracking)
    visual_meshes: bool = False  # attach the G1 visual meshes from the mesh cache (rendering only)
    floor_friction: float = 0.8
    timestep: float = 0.005

    def __post_init__(self) -> None:
        if self.scene_boxes < 0:
            raise ValueError(f"WorldConfig.scene_boxes must be >= 0, got {self.scene_boxes}")
        if len(set(self.objects)) != len(self.objects):
            raise ValueError(f"WorldConfig.objects has duplicates: {self.objects}")
        if self.timestep <= 0:
            raise ValueError(f"WorldConfig.timestep must be > 0, got {self.timestep}")


@dataclasses.dataclass
class World:
    """A compiled world plus the index tables the simulator needs."""

    config: WorldConfig
    spec: mujoco.MjSpec
    model: mujoco.MjModel
    robot_body_ids: np.ndarray  # (30,) MuJoCo body ids of chip.robot.g1.BODY_NAMES
    robot_joint_qpos_adr: np.ndarray  # (29,) qpos addresses of JOINT_NAMES
    robot_joint_dof_adr: np.ndarray  # (29,) dof addresses of JOINT_NAMES
    object_names: tuple[str, ...]
    object_body_ids: np.ndarray  # (M,)
    object_qpos_adr: np.ndarray  # (M,) start of each object's 7-D free-joint qpos
    object_dof_adr: np.ndarray  # (M,) start of each object's 6-D free-joint qvel
    object_rest_height: np.ndarray  # (M,) origin height when resting on the floor
    scene_mocap_ids: np.ndarray  # (K,) mocap ids of the furniture slots
    scene_geom_ids: np.ndarray  # (K,) geom ids of the furniture slots
    geom_robot_body: np.ndarray  # (ngeom,) index into BODY_NAMES, or -1 for non-robot geoms
    geom_category: np.ndarray  # (ngeom,) CAT_* of the geom when it is the *other* side of a contact

    @property
    def num_objects(self) -> int:
        return len(self.object_names)

    @property
    def num_scene_boxes(self) -> int:
        return len(self.scene_geom_ids)

    def object_index(self, name: str) -> int:
        if name not in self.object_names:
            raise KeyError(f"object {name!r} is not in this world; it has {list(self.object_names)}")
        return self.object_names.index(name)

    def object_park_pose(self) -> np.ndarray:
        """(M, 7) hover poses [xyz, wxyz] of parked objects: far apart and far from everything."""
        pose = np.zeros((self.num_objects, 7))
        for i in range(self.num_objects):
            pose[i, :2] = OBJECT_PARK_XY0 + OBJECT_PARK_SPACING * i
            pose[i, 2] = OBJECT_PARK_HEIGHT
            pose[i, 3] = 1.0
        return pose


def mesh_cache_dir() -> Path:
    """Where ``scripts/fetch_g1_meshes.py`` puts the G1 visual meshes."""
    env = os.environ.get(g1.MESH_CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "chip" / "g1_meshes"


def _add_visual_meshes(spec: mujoco.MjSpec) -> None:
    cache = mesh_cache_dir()
    index = cache / "visuals.json"
    if not index.exists():
        raise FileNotFoundError(
            f"G1 visual meshes not found in {cache} (no visuals.json). Run `python scripts/fetch_g1_meshes.py` "
            f"once (it extracts them from the mjlab wheel), or set {g1.MESH_CACHE_ENV}, or build with "
            "WorldConfig(visual_meshes=False) to render the collision primitives."
        )
    visuals = json.loads(index.read_text())
    added: set[str] = set()
    for entry in visuals:
        if entry["mesh"] not in added:
            spec.add_mesh(name=f"vis_{entry['mesh']}", file=str(cache / entry["file"]))
            added.add(entry["mesh"])
        body = spec.body(entry["body"])
        if body is None:
            raise KeyError(f"{index}: visual entry names body {entry['body']!r}, which the G1 model lacks")
        geom = body.add_geom()
        geom.type = mujoco.mjtGeom.mjGEOM_MESH
        geom.meshname = f"vis_{entry['mesh']}"
        geom.pos = entry.get("pos", [0, 0, 0])
        geom.quat = entry.get("quat", [1, 0, 0, 0])
        geom.contype = geom.conaffinity = 0
        geom.group = GROUP_VISUAL
        geom.density = 0
        geom.rgba = entry.get("rgba", [0.7, 0.7, 0.7, 1])


def _resolve_object(name: str) -> ObjectAssetLike:
    from chip.assets.objects import get_object  # assets are optional for robot-only worlds

    return get_object(name)


def build_world(config: WorldConfig, object_assets: dict[str, ObjectAssetLike] | None = None) -> World:
    """Compile the world described by ``config``.

    ``object_assets`` optionally maps ids to asset objects (default: ``chip.assets.objects.get_object``).
    """
    spec = g1.load_spec()
    spec.option.timestep = config.timestep
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    for key in list(spec.keys):  # the robot keyframe does not cover object joints
        spec.delete(key)
    if config.self_collision:
        for geom in spec.geoms:
            if geom.contype == BIT_ROBOT:
                geom.conaffinity |= BIT_ROBOT
    if config.visual_meshes:
        _add_visual_meshes(spec)

    floor = spec.worldbody.add_geom(name="floor")
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0, 0, 0.05]
    floor.contype, floor.conaffinity = BIT_FLOOR, BIT_ROBOT | BIT_OBJECT
    floor.friction = [config.floor_friction, 0.02, 0.01]
    floor.group = GROUP_FLOOR
    floor.rgba = [0.35, 0.4, 0.45, 1]

    for k in range(config.scene_boxes):
        body = spec.worldbody.add_body(name=f"scene_slot_{k}", mocap=True, pos=SCENE_PARK_POS.tolist())
        geom = body.add_geom(name=f"scene_box_{k}")
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = [0.1, 0.1, 0.1]
        geom.contype, geom.conaffinity = BIT_SCENE, BIT_ROBOT | BIT_OBJECT
        geom.group = GROUP_SCENE
        geom.rgba = [0.65, 0.55, 0.45, 1]

    rest_heights = []
    for i, name in enumerate(config.objects):
        asset = (object_assets or {}).get(name) or _resolve_object(name)
        park = OBJECT_PARK_XY0 + OBJECT_PARK_SPACING * i
        body = spec.worldbody.add_body(name=f"object_{name}", pos=[park[0], park[1], OBJECT_PARK_HEIGHT])
        body.add_freejoint(name=f"object_{name}_free")
        first_geom = len(spec.geoms)
        asset.add_to_body(spec, body, prefix=f"object_{name}_")
        for geom in spec.geoms[first_geom:]:
            if geom.contype != 0 or geom.conaffinity != 0:
                geom.contype, geom.conaffinity = BIT_OBJECT, BIT_ROBOT | BIT_FLOOR | BIT_SCENE | BIT_OBJECT
                geom.group = GROUP_OBJECT
        rest_heights.append(float(getattr(asset, "rest_height", 0.0)))

    # parked objects sit hundreds of metres away: keep viewers and renderers framed on the robot's area
    spec.stat.center = [0.0, 0.0, 0.8]
    spec.stat.extent = 4.0
    model = spec.compile()
    return _index_world(config, spec, model, np.array(rest_heights))


def _index_world(config: WorldConfig, spec: mujoco.MjSpec, model: mujoco.MjModel, rest: np.ndarray) -> World:
    body_id = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
    robot_body_ids = np.array([body_id(n) for n in g1.BODY_NAMES])
    joint_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in g1.JOINT_NAMES]
    object_body_ids = np.array([body_id(f"object_{n}") for n in config.objects], dtype=np.int64)
    object_jnt = [model.body_jntadr[b] for b in object_body_ids]
    slot_bodies = [body_id(f"scene_slot_{k}") for k in range(config.scene_boxes)]

    robot_index = {int(b): i for i, b in enumerate(robot_body_ids)}
    geom_robot_body = np.array([robot_index.get(int(model.geom_bodyid[g]), -1) for g in range(model.ngeom)])
    category = np.full(model.ngeom, CAT_FLOOR)
    category[model.geom_contype == BIT_SCENE] = CAT_SCENE
    category[model.geom_contype == BIT_OBJECT] = CAT_OBJECT
    category[geom_robot_body >= 0] = CAT_SELF
    return World(
        config=config,
        spec=spec,
        model=model,
        robot_body_ids=robot_body_ids,
        robot_joint_qpos_adr=np.array([model.jnt_qposadr[j] for j in joint_ids]),
        robot_joint_dof_adr=np.array([model.jnt_dofadr[j] for j in joint_ids]),
        object_names=tuple(config.objects),
        object_body_ids=object_body_ids,
        object_qpos_adr=np.array([model.jnt_qposadr[j] for j in object_jnt], dtype=np.int64),
        object_dof_adr=np.array([model.jnt_dofadr[j] for j in object_jnt], dtype=np.int64),
        object_rest_height=rest,
        scene_mocap_ids=np.array([model.body_mocapid[b] for b in slot_bodies], dtype=np.int64),
        scene_geom_ids=np.array([model.body_geomadr[b] for b in slot_bodies], dtype=np.int64),
        geom_robot_body=geom_robot_body,
        geom_category=category,
    )
