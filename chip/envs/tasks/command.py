"""``TaskCommand``: the goal of a Stage-III task (navigation, relocation, compositional) in a furnished room.

Per env: a room of the split (``ScenePools``), a start on free floor, a random heading, for relocation and the
compositional task one of the five objects (uniform per env) resting on free floor, and a target on free
floor (``goals.sample_point``). The robot starts in the "stand" keyframe at rest.

Phases: 0 = navigation (goal = planar target; compositional: the object's current position), 1 = relocation
(goal = the object's 3-D target). Navigation starts and stays in 0, relocation in 1; the compositional task
starts in 0 and switches once, in the step where the base first comes within the object's reach radius
(object xy radius + ``reach_margin``): the scripted state machine. Rewards of a phase are gated by the phase
the step *started* in, so the navigation success bonus is paid in the switching step.

``compute_metrics`` (after each sim step) measures the distances, advances the state machine and the
relocation hold timer, and keeps last step's distances for the improvement rewards; ``self.metrics`` holds
this step's values (rewards, terminations, evaluation).
"""

from __future__ import annotations

import numpy as np
import torch

from chip.context.goal import human_goal, object_goal
from chip.envs.tasks.config import TaskEnvConfig, check_task
from chip.envs.tasks.goals import ScenePools, sample_point, split_scenes
from chip.robot import g1
from chip.utils.rotations import quat_from_yaw

NAV, RELOC = 0, 1
NUM_PROMPTS = 4  # push, lift and move, pull, kick (``chip.envs.tasks.context.PROMPTS``)


def object_radius_xy(asset) -> float:
    """Half-diagonal of an object's xy bounding box [m] (its footprint lies within this radius)."""
    b = asset.bounds
    return float(np.linalg.norm(np.abs(b[:, :2]).max(0)))


class TaskCommand:
    """The command interface of ``chip.envs.commands`` for ``task`` with settings ``cfg``."""

    def __init__(self, task: str, cfg: TaskEnvConfig, seed: int = 0) -> None:
        check_task(task)
        self.task, self.cfg, self.seed = task, cfg, seed
        self.objects = tuple(cfg.objects)
        self.uses_objects = task != "navigation"
        if self.uses_objects and not self.objects:
            raise ValueError(f"task={task!r} needs env.objects (got an empty list)")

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
        self.pools = ScenePools.build(split_scenes(c.split, c.scenes), c.pool_points, c.robot_clearance, dev,
                                      self.seed, env.sim.world.num_scene_boxes)  # fmt: skip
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
        self.hold_steps = int(round(c.hold_s / env.dt))
        self.nav_done = z(dtype=torch.bool, device=dev)
        k = self.pools.box_pos.shape[1]
        self.box_pos, self.box_half, self.box_yaw = z(k, 3), z(k, 3), z(k)
        self.box_valid = z(k, dtype=torch.bool, device=dev)
        if not self.uses_objects and self.objects:  # navigation: every object parked, once
            env.sim.set_active_objects(torch.arange(n, device=dev),
                                       torch.zeros(n, len(self.objects), dtype=torch.bool, device=dev))  # fmt: skip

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
        """Planar navigation goal (N, 2): the target, or the object's position in the compositional task."""
        if self.task == "compositional":
            return (self.object_pose()[0] if obj_pos is None else obj_pos)[:, :2]
        return self.target[:, :2]

    def goal_tensor(self) -> torch.Tensor:
        """The padded 10-D goal (N, 10) of each env's phase (``chip.context.goal``)."""
        sim = self.env.sim
        root_pos, root_quat = sim.root_pos, sim.root_quat
        human = human_goal(root_pos, root_quat, self.nav_goal_xy())
        obj = object_goal(root_pos, root_quat, self.target)
        return torch.where((self.phase == RELOC)[:, None], obj, human)

    # ------------------------------------------------------------------ command interface
    def resample(self, env_ids: torch.Tensor, scene_ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """New episodes in ``env_ids`` (rooms ``scene_ids`` (E,) indices into the pools, default uniform)."""
        env, c, p, dev = self.env, self.cfg, self.pools, self.device
        e, gen = env_ids.numel(), env.generator
        scene = torch.randint(p.num_scenes, (e,), device=dev, generator=gen) if scene_ids is None else \
            scene_ids.to(dev).long()  # fmt: skip
        self.scene[env_ids] = scene
        for buf, src in ((self.box_pos, p.box_pos), (self.box_half, p.box_half), (self.box_yaw, p.box_yaw),
                         (self.box_valid, p.box_valid)):  # fmt: skip
            buf[env_ids] = src[scene]
        env.sim.set_scene(env_ids, p.box_pos[scene], p.box_half[scene], p.box_yaw[scene], p.box_valid[scene])
        pts, clear, ok = p.points[scene], p.clearance[scene], p.point_valid[scene]  # (E, P, 2), (E, P), (E, P)
        anywhere = dict(d_min=0.0, d_max=float("inf"), generator=gen)
        zero2 = torch.zeros(e, 2, device=dev)
        yaw = (torch.rand(e, device=dev, generator=gen) * 2 - 1) * torch.pi
        state = {}
        if self.uses_objects:
            obj = torch.randint(len(self.objects), (e,), device=dev, generator=gen)
            r = self.obj_radius[obj]
            fits = ok & (clear >= (r + c.object_clearance_margin)[:, None])
            obj_xy = sample_point(pts, fits, zero2, **anywhere)
            tgt_xy = sample_point(pts, fits, obj_xy, c.reloc_distance[0], c.reloc_distance[1], gen)
            lo, hi = (c.comp_distance if self.task == "compositional" else
                      (r + c.reloc_start_gap[0], r + c.reloc_start_gap[1]))  # fmt: skip
            start = sample_point(pts, ok, obj_xy, lo, hi, gen)
            rest = self.obj_rest[obj]
            self.object_index[env_ids] = obj
            self.target[env_ids] = torch.cat((tgt_xy, rest[:, None]), -1)
            self.nav_radius[env_ids] = r + c.reach_margin
            active = torch.nn.functional.one_hot(obj, len(self.objects)).bool()  # (E, O)
            env.sim.set_active_objects(env_ids, active)
            obj_pos = torch.cat((obj_xy, rest[:, None]), -1)
            obj_yaw = (torch.rand(e, device=dev, generator=gen) * 2 - 1) * torch.pi
            m = active[..., None]
            state["object_pos"] = torch.where(m, obj_pos[:, None], self._park[:, :3])
            state["object_quat"] = torch.where(m, quat_from_yaw(obj_yaw)[:, None], self._park[:, 3:])
            state["object_lin_vel"] = state["object_ang_vel"] = torch.zeros(e, len(self.objects), 3, device=dev)
            nav_goal = obj_xy
        else:
            start = sample_point(pts, ok, zero2, **anywhere)
            tgt_xy = sample_point(pts, ok, start, c.nav_distance[0], c.nav_distance[1], gen)
            self.target[env_ids] = torch.cat((tgt_xy, torch.zeros(e, 1, device=dev)), -1)
            self.nav_radius[env_ids] = c.success_radius
            obj_pos, nav_goal = torch.zeros(e, 3, device=dev), tgt_xy
        self.phase[env_ids] = RELOC if self.task == "relocation" else NAV
        self.nav_done[env_ids] = False
        self.hold[env_ids] = 0
        self.prompt[env_ids] = torch.randint(NUM_PROMPTS, (e,), device=dev, generator=gen)
        self.nav_prev[env_ids] = (start - nav_goal).norm(dim=-1)
        self.obj_prev[env_ids] = (obj_pos - self.target[env_ids]).norm(dim=-1)
        root = torch.cat((start, torch.full((e, 1), float(g1.STAND_ROOT_POS[2]), device=dev)), -1)
        state.update(root_pos=root, root_quat=quat_from_yaw(yaw),
                     joint_pos=torch.as_tensor(g1.DEFAULT_JOINT_POS, dtype=torch.float32, device=dev).expand(e, -1))
        return state

    def advance(self, dt: float) -> None:
        pass

    def finished(self) -> torch.Tensor:
        return torch.zeros(self.env.num_envs, dtype=torch.bool, device=self.device)  # episodes end by the cap

    def next_target(self) -> torch.Tensor:
        return self.target

    def compute_metrics(self, target) -> None:
        """This step's distances, events and the state machine (module docstring); ``self.metrics``."""
        sim, c = self.env.sim, self.cfg
        base = sim.root_pos  # (N, 3) pelvis
        obj_pos, _ = self.object_pose()
        phase = self.phase.clone()  # the phase this step started in (gates the rewards)
        d_nav = (base[:, :2] - self.nav_goal_xy(obj_pos)).norm(dim=-1)
        d_obj = (obj_pos - self.target).norm(dim=-1)
        d_obj_xy = (obj_pos[:, :2] - self.target[:, :2]).norm(dim=-1)
        in_nav = d_nav < self.nav_radius
        nav_success = (phase == NAV) & in_nav & ~self.nav_done
        in_reloc = (phase == RELOC) & (d_obj < c.success_radius)
        hold = torch.where(in_reloc, self.hold + 1, 0)
        scene_force = sim.contact_forces[..., 1]  # (N, L) against furniture
        self.metrics = {
            "phase": phase, "d_nav": d_nav, "d_nav_prev": self.nav_prev.clone(), "in_nav": in_nav,
            "d_obj": d_obj, "d_obj_prev": self.obj_prev.clone(), "d_obj_xy": d_obj_xy,
            "nav_success": nav_success, "reloc_success": (phase == RELOC) & (hold >= self.hold_steps),
            "fallen": base[:, 2] < c.fall_height, "scene_force": scene_force,
            "collision_frame": ((scene_force > 1.0) & ~self.foot).any(-1),  # the paper's Coll. frame
        }  # fmt: skip
        # state for the next step (in place: persistent buffers)
        self.nav_done |= in_nav & (phase == NAV)
        if self.task == "compositional":
            self.phase.copy_(torch.where(nav_success, RELOC, self.phase))
        self.hold.copy_(hold)
        self.nav_prev.copy_(d_nav)
        self.obj_prev.copy_(d_obj)

    def metrics_log(self) -> dict[str, torch.Tensor]:
        m = self.metrics
        log = {"Task/nav_distance": m["d_nav"].mean(), "Task/collision_frames": m["collision_frame"].float().mean()}
        if self.uses_objects:
            log["Task/object_distance"] = m["d_obj"].mean()
            log["Task/relocation_phase"] = (m["phase"] == RELOC).float().mean()
        return log
