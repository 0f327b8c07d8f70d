"""``TaskCommand``: the base of every Stage-III task (a furnished room, a goal, phases); tasks are subclasses.

Per env: a room of the split (``ScenePools``), a random heading, and what the task's ``place`` puts on the free
floor (``goals.sample_point``): a start, a target, for object tasks one of the five objects (uniform per env).
The robot starts in the "stand" keyframe at rest.

Phases: 0 = navigation (goal = planar target), 1 = relocation (goal = the object's 3-D target). A task starts
in ``start_phase`` and may switch in ``next_phase`` (the compositional task, once). Rewards of a phase are gated
by the phase the step *started* in, so the navigation success bonus is paid in the switching step.

``compute_metrics`` (after each sim step) measures the distances, advances the phase and the relocation hold
timer, and keeps last step's distances for the improvement rewards: this step's values are the typed
``GoalCommand`` properties (``chip.envs.commands.base``) the terms read; ``self.metrics`` is a flat view of the
same tensors for logs and evaluation. ``outcome`` is the task's success metric over finished episodes.

A subclass sets ``uses_objects`` / ``start_phase`` and implements ``place``, and may override ``nav_goal_xy``,
``next_phase`` and ``outcome``; it registers with ``chip.envs.tasks.registry.register_task`` (docs/stage3.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from chip.context.goal import human_goal, object_goal
from chip.envs.tasks.config import TaskEnvConfig
from chip.envs.tasks.goals import ScenePools, sample_point, split_scenes
from chip.envs.tasks.registry import TaskConfig
from chip.robot import g1
from chip.utils.rotations import quat_from_yaw

NAV, RELOC = 0, 1
NUM_PROMPTS = 4  # push, lift and move, pull, kick (``chip.envs.tasks.context.PROMPTS``)


def object_radius_xy(asset) -> float:
    """Half-diagonal of an object's xy bounding box [m] (its footprint lies within this radius)."""
    b = asset.bounds
    return float(np.linalg.norm(np.abs(b[:, :2]).max(0)))


@dataclass
class EpisodeEnd:
    """What the eval keeps of each finished episode (E,) for a task's ``outcome``."""

    reached: torch.Tensor  # bool: the navigation phase's region was reached at some step
    d_nav: torch.Tensor  # final base → navigation goal xy distance [m]
    d_obj_xy: torch.Tensor  # final object → target xy distance [m]
    fell: torch.Tensor  # bool: the base fell at some step
    radius: float  # env.success_radius [m]


@dataclass
class Placement:
    """What ``place`` decides for E new episodes (the base class does the rest of the reset)."""

    start: torch.Tensor  # (E, 2) robot start xy
    target: torch.Tensor  # (E, 3) navigation target (z = 0) or the object's target (z = its rest height)
    nav_radius: torch.Tensor  # (E,) navigation success radius
    object_index: torch.Tensor | None = None  # (E,) long, objects tasks only
    object_pos: torch.Tensor | None = None  # (E, 3) the object's start


class TaskCommand:
    """The command interface of ``chip.envs.commands`` for one registered task (``name``, ``config_cls``)."""

    name: ClassVar[str] = ""
    config_cls: ClassVar[type[TaskConfig]] = TaskConfig
    uses_objects: ClassVar[bool] = False  # one of env.objects per env (its relocation phase carries text)
    start_phase: ClassVar[int] = NAV

    def __init__(
        self,
        cfg: TaskEnvConfig,
        task_cfg: TaskConfig | None = None,
        seed: int = 0,
        context=None,
    ) -> None:
        self.cfg, self.seed = cfg, seed
        self.task_cfg = task_cfg if task_cfg is not None else self.config_cls()
        self.context_spec = context  # (schema, bps, prompts) of the policy's ``context`` group, or None
        self.objects = tuple(cfg.objects)
        if self.uses_objects and not self.objects:
            raise ValueError(f"task={self.name!r} needs env.objects (got an empty list)")

    @property
    def task(self) -> str:
        return self.name

    @property
    def relocating(self) -> torch.Tensor:
        """(N,) bool: the env is in its relocation phase (its goal is the object's target)."""
        return self.phase == RELOC

    # ------------------------------------------------------------------ setup
    def world_config(self, cfg, device: str):
        from chip.assets.scenes import MAX_SCENE_BOXES
        from chip.sim import WorldConfig

        self.device = device
        # every task shares one world layout (all objects, all furniture slots): one compiled model for all
        return WorldConfig(objects=self.objects, scene_boxes=MAX_SCENE_BOXES, self_collision=cfg.self_collision)

    def bind(self, env) -> None:
        from chip.assets.objects import get_object

        self.env = env
        c, dev, n = self.cfg, env.device, env.num_envs
        self.pools = ScenePools.build(
            split_scenes(c.split, c.scenes),
            c.pool_points,
            c.robot_clearance,
            dev,
            self.seed,
            env.sim.world.num_scene_boxes,
        )
        assets = [get_object(o) for o in self.objects]
        f32 = dict(dtype=torch.float32, device=dev)
        self.obj_radius = torch.tensor([object_radius_xy(a) for a in assets], **f32)  # (O,)
        self.obj_rest = torch.tensor([a.rest_height for a in assets], **f32)  # (O,)
        self._park = torch.as_tensor(env.sim.world.object_park_pose(), **f32)  # (O, 7)
        self.kp = torch.as_tensor(g1.KP, **f32)
        self.kd = torch.as_tensor(2 * 2.0 * g1.ARMATURE * g1.NATURAL_FREQ, **f32)  # kv of assets/g1/g1.xml (ζ = 2)
        self.effort = torch.as_tensor(g1.EFFORT_LIMIT, **f32)
        self.foot = torch.tensor([b in g1.FOOT_BODIES for b in g1.BODY_NAMES], device=dev)  # (L,)
        z = lambda *s, **kw: torch.zeros(n, *s, **(kw or f32))  # noqa: E731
        long = dict(dtype=torch.long, device=dev)
        self.scene, self.object_index, self.prompt = z(**long), z(**long) - 1, z(**long)
        self.phase = z(**long)
        self.target = z(3)  # (N, 3) navigation target (z = 0) or object target (z = rest height)
        self.nav_radius = z()  # (N,) navigation success radius (compositional: the object's reach radius)
        self.nav_prev, self.obj_prev = z(), z()
        self.hold = z(**long)  # control steps the object has stayed within the success radius
        self.hold_steps = int(round(self.task_cfg.hold_s / env.dt))
        self.nav_done = z(dtype=torch.bool, device=dev)
        k = self.pools.box_pos.shape[1]
        self.box_pos, self.box_half, self.box_yaw = z(k, 3), z(k, 3), z(k)
        self.box_valid = z(k, dtype=torch.bool, device=dev)
        if not self.uses_objects and self.objects:  # navigation: every object parked, once
            env.sim.set_active_objects(
                torch.arange(n, device=dev), torch.zeros(n, len(self.objects), dtype=torch.bool, device=dev)
            )
        self.context = None
        if self.context_spec is not None:
            from chip.envs.tasks.context import TaskContext

            self.context = TaskContext(env, *self.context_spec)

    # ------------------------------------------------------------------ state
    def object_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World pose of each env's object (N, 3), (N, 4); zeros / identity where the task has none."""
        sim, n = self.env.sim, self.env.num_envs
        if not self.uses_objects:
            quat = torch.zeros(n, 4, device=self.device)
            quat[:, 0] = 1.0
            return torch.zeros(n, 3, device=self.device), quat
        i = self.object_index.clamp(min=0)
        ar = torch.arange(n, device=self.device)
        return sim.object_pos_w[ar, i], sim.object_quat_w[ar, i]

    def nav_goal_xy(self, obj_pos: torch.Tensor | None = None) -> torch.Tensor:
        """Planar navigation goal (N, 2) of every env (``navigation_goal``)."""
        return self.navigation_goal(self.target[:, :2], self.object_pose()[0] if obj_pos is None else obj_pos)

    def goal_tensor(self) -> torch.Tensor:
        """The padded 10-D goal (N, 10) of each env's phase (``chip.context.goal``), built now; the observation
        groups read ``self.goal``, built once per refresh by ``next_target``."""
        sim = self.env.sim
        root_pos, root_quat = sim.root_pos, sim.root_quat
        human = human_goal(root_pos, root_quat, self.nav_goal_xy())
        obj = object_goal(root_pos, root_quat, self.target)
        return torch.where(self.relocating[:, None], obj, human)

    # ------------------------------------------------------------------ command interface
    def resample(self, env_ids: torch.Tensor, scene_ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """New episodes in ``env_ids`` (rooms ``scene_ids`` (E,) indices into the pools, default uniform)."""
        env, p, dev = self.env, self.pools, self.device
        e, gen = env_ids.numel(), env.generator
        scene = (
            torch.randint(p.num_scenes, (e,), device=dev, generator=gen)
            if scene_ids is None
            else scene_ids.to(dev).long()
        )
        self.scene[env_ids] = scene
        for buf, src in (
            (self.box_pos, p.box_pos),
            (self.box_half, p.box_half),
            (self.box_yaw, p.box_yaw),
            (self.box_valid, p.box_valid),
        ):
            buf[env_ids] = src[scene]
        env.sim.set_scene(env_ids, p.box_pos[scene], p.box_half[scene], p.box_yaw[scene], p.box_valid[scene])
        pts, clear, ok = p.points[scene], p.clearance[scene], p.point_valid[scene]  # (E, P, 2), (E, P), (E, P)
        yaw = (torch.rand(e, device=dev, generator=gen) * 2 - 1) * torch.pi
        plan = self.place(env_ids, pts, ok, clear, gen)
        start, state = plan.start, {}
        self.target[env_ids] = plan.target
        self.nav_radius[env_ids] = plan.nav_radius
        if self.uses_objects:
            obj = plan.object_index
            self.object_index[env_ids] = obj
            active = torch.nn.functional.one_hot(obj, len(self.objects)).bool()  # (E, O)
            env.sim.set_active_objects(env_ids, active)
            obj_pos = plan.object_pos
            obj_yaw = (torch.rand(e, device=dev, generator=gen) * 2 - 1) * torch.pi
            m = active[..., None]
            state["object_pos"] = torch.where(m, obj_pos[:, None], self._park[:, :3])
            state["object_quat"] = torch.where(m, quat_from_yaw(obj_yaw)[:, None], self._park[:, 3:])
            state["object_lin_vel"] = state["object_ang_vel"] = torch.zeros(e, len(self.objects), 3, device=dev)
        else:
            obj_pos = torch.zeros(e, 3, device=dev)
        nav_goal = self.navigation_goal(plan.target[:, :2], obj_pos)
        self.phase[env_ids] = self.start_phase
        self.nav_done[env_ids] = False
        self.hold[env_ids] = 0
        self.prompt[env_ids] = torch.randint(NUM_PROMPTS, (e,), device=dev, generator=gen)
        self.nav_prev[env_ids] = (start - nav_goal).norm(dim=-1)
        self.obj_prev[env_ids] = (obj_pos - self.target[env_ids]).norm(dim=-1)
        root = torch.cat((start, torch.full((e, 1), float(g1.STAND_ROOT_POS[2]), device=dev)), -1)
        state.update(
            root_pos=root,
            root_quat=quat_from_yaw(yaw),
            joint_pos=torch.as_tensor(g1.DEFAULT_JOINT_POS, dtype=torch.float32, device=dev).expand(e, -1),
        )
        return state

    # ------------------------------------------------------------------ the task's part
    def navigation_goal(self, target_xy: torch.Tensor, obj_pos: torch.Tensor) -> torch.Tensor:
        """Planar navigation goal (B, 2) of targets (B, 2) and object positions (B, 3); default: the target."""
        return target_xy

    def place(
        self,
        env_ids: torch.Tensor,
        points: torch.Tensor,
        admissible: torch.Tensor,
        clearance: torch.Tensor,
        generator: torch.Generator,
    ) -> Placement:
        """Start, target (and object) of new episodes in ``env_ids`` (E,), on the free-floor pool points (E, P, 2)
        of their rooms (``admissible`` (E, P) bool, ``clearance`` (E, P) [m])."""
        raise NotImplementedError(f"task {self.name!r}: TaskCommand subclasses implement place()")

    def next_phase(self, phase: torch.Tensor, nav_success: torch.Tensor) -> torch.Tensor:
        """The phase (N,) long of the next step; default: no switch."""
        return phase

    def outcome(self, ep: EpisodeEnd) -> tuple[torch.Tensor, torch.Tensor]:
        """(success (E,) bool, Dist (E,) [m]) of finished episodes: the task's success metric."""
        raise NotImplementedError(f"task {self.name!r}: TaskCommand subclasses implement outcome()")

    # helpers the tasks compose
    def place_object(
        self, points, admissible, clearance, generator, target_distance, start_range, reach_margin: float
    ) -> Placement:
        """One of ``env.objects`` per episode on floor where it fits, its target ``target_distance`` (lo, hi) [m]
        away, the start at ``start_range(object radius) -> (lo, hi)`` [m] from the object; the navigation radius
        around it: its xy radius + ``reach_margin``."""
        c, e = self.cfg, points.shape[0]
        anywhere = dict(d_min=0.0, d_max=float("inf"), generator=generator)
        obj = torch.randint(len(self.objects), (e,), device=self.device, generator=generator)
        r = self.obj_radius[obj]
        fits = admissible & (clearance >= (r + c.object_clearance_margin)[:, None])
        obj_xy = sample_point(points, fits, torch.zeros(e, 2, device=self.device), **anywhere)
        lo_t, hi_t = target_distance
        tgt_xy = sample_point(points, fits, obj_xy, lo_t, hi_t, generator)
        lo, hi = start_range(r)
        start = sample_point(points, admissible, obj_xy, lo, hi, generator)
        rest = self.obj_rest[obj]
        return Placement(
            start, torch.cat((tgt_xy, rest[:, None]), -1), r + reach_margin, obj, torch.cat((obj_xy, rest[:, None]), -1)
        )

    def place_navigation(self, points, admissible, generator, distance=(0.0, float("inf"))) -> Placement:
        """A start anywhere on the free floor, the target ``distance`` (lo, hi) [m] away (z = 0)."""
        e = points.shape[0]
        start = sample_point(points, admissible, torch.zeros(e, 2, device=self.device), 0.0, float("inf"), generator)
        lo, hi = distance
        tgt_xy = sample_point(points, admissible, start, lo, hi, generator)
        return Placement(
            start,
            torch.cat((tgt_xy, torch.zeros(e, 1, device=self.device)), -1),
            torch.full((e,), self.cfg.success_radius, device=self.device),
        )

    def advance(self, dt: float) -> None:
        pass

    def finished(self) -> torch.Tensor:
        return torch.zeros(self.env.num_envs, dtype=torch.bool, device=self.device)  # episodes end by the cap

    def next_target(self) -> torch.Tensor:
        """The targets (N, 3); also builds this refresh's goal tensor ``self.goal`` (N, 10) once, which the
        critic's ``goal`` group and the policy's ``context`` group both read (the core calls this first)."""
        self.goal = self.goal_tensor()
        return self.target

    def compute_metrics(self, target) -> None:
        """This step's distances, events and the state machine (module docstring): the ``GoalCommand`` properties
        the terms read, and ``self.metrics``, a view of the same tensors for logs and evaluation."""
        sim, c = self.env.sim, self.cfg
        base = sim.root_pos  # (N, 3) pelvis
        obj_pos, _ = self.object_pose()
        phase = self.phase.clone()  # the phase this step started in (gates the rewards)
        d_nav = (base[:, :2] - self.nav_goal_xy(obj_pos)).norm(dim=-1)
        d_obj = (obj_pos - self.target).norm(dim=-1)
        in_nav = d_nav < self.nav_radius
        nav_success = (phase == NAV) & in_nav & ~self.nav_done
        hold = torch.where((phase == RELOC) & (d_obj < c.success_radius), self.hold + 1, 0)
        self.step_phase = phase
        self.nav_distance, self.nav_distance_prev, self.in_nav_region = d_nav, self.nav_prev.clone(), in_nav
        self.object_distance, self.object_distance_prev = d_obj, self.obj_prev.clone()
        self.nav_success = nav_success
        self.reloc_success = (phase == RELOC) & (hold >= self.hold_steps)
        self.fallen = base[:, 2] < c.fall_height
        self.scene_force = sim.contact_forces[..., 1]  # (N, L) against furniture
        self.metrics = {
            "phase": phase,
            "d_nav": d_nav,
            "d_nav_prev": self.nav_distance_prev,
            "in_nav": in_nav,
            "d_obj": d_obj,
            "d_obj_prev": self.object_distance_prev,
            "d_obj_xy": (obj_pos[:, :2] - self.target[:, :2]).norm(dim=-1),
            "nav_success": nav_success,
            "reloc_success": self.reloc_success,
            "fallen": self.fallen,
            "scene_force": self.scene_force,
            "collision_frame": ((self.scene_force > 1.0) & ~self.foot).any(-1),  # the paper's Coll. frame
        }
        # state for the next step (in place: persistent buffers)
        self.nav_done |= in_nav & (phase == NAV)
        self.phase.copy_(self.next_phase(self.phase, nav_success))
        self.hold.copy_(hold)
        self.nav_prev.copy_(d_nav)
        self.obj_prev.copy_(d_obj)

    def metrics_log(self) -> dict[str, torch.Tensor]:
        m = self.metrics
        log = {
            "Task/nav_distance": self.nav_distance.mean(),
            "Task/collision_frames": m["collision_frame"].float().mean(),
        }
        if self.uses_objects:
            log["Task/object_distance"] = self.object_distance.mean()
            log["Task/relocation_phase"] = (self.step_phase == RELOC).float().mean()
        return log
