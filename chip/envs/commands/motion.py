"""``MotionCommand``: the reference motion the policy tracks (clip, time, objects and scene of each env).

Objects: the world holds one free body per object asset of the library's clips; a world whose clip has no
object in a world slot parks it (``WarpSimulator.set_active_objects``). Scenes: clips with a scene run in worlds
whose furniture slots hold that scene (``WarpSimulator.set_scene``), set at every reset. Reference-state
initialisation (RSI): new episodes start at ``library.sample`` (source weights, uniform start time).

Observation slots follow the clip, not the world: observation slot k holds the clip's own k-th object
(``obs_slot_table``), whichever world slot simulates it, so in a world holding several assets every clip
sees its object in slot 0. Rewards and terminations use all world slots.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from chip.envs.tracking.rewards import tracking_errors
from chip.robot import g1


def object_slot_table(clip_object_assets: list[list[str]], max_objects: int) -> tuple[tuple[str, ...], np.ndarray]:
    """World object assets (sorted unique) and, per clip, which clip object feeds each world slot.

    Returns (assets (M,), src (C, M) int64: index of the clip's object in slot m, -1 where the clip has none).
    A clip with two objects of the same asset only drives the first (the world has one body per asset).
    """
    assets = tuple(sorted({a for clip in clip_object_assets for a in clip}))
    src = np.full((len(clip_object_assets), len(assets)), -1, dtype=np.int64)
    for c, clip in enumerate(clip_object_assets):
        for o, a in enumerate(clip[:max_objects]):
            m = assets.index(a)
            if src[c, m] >= 0:
                warnings.warn(f"clip {c} has several '{a}' objects; only the first is simulated", stacklevel=2)
                continue
            src[c, m] = o
    return assets, src


def obs_slot_table(src: np.ndarray, num_obs_slots: int) -> np.ndarray:
    """Per clip, the world slot that holds the clip's k-th object (C, K) int64; -1 where none is simulated."""
    out = np.full((src.shape[0], num_obs_slots), -1, dtype=np.int64)
    for c, m in zip(*np.nonzero(src >= 0)):
        if src[c, m] < num_obs_slots:
            out[c, src[c, m]] = m
    return out


class MotionCommand:
    """Track the clips of ``library``; ``obs_objects`` object slots K in the observation.

    Implements ``chip.envs.commands.base.TrackingCommand`` (the typed inputs of the Stage-I terms). ``context`` =
    (schema, bps, horizon_s): the prior's context of each env's clip, ``self.context`` (``ClipContext``, for the
    ``skill_context`` observation term), else None."""

    def __init__(self, library, obs_objects: int = 1, scene_boxes: int = 0, context=None) -> None:
        self.lib = library
        self.context_spec, self.context = context, None
        self.obs_objects = obs_objects
        self.scene_boxes = scene_boxes
        self.object_assets, self._src_np = object_slot_table(library.clip_object_assets, max(library.max_objects, 0))
        self.num_objects = len(self.object_assets)
        self._mixed_presence = bool(self.num_objects) and not bool((self._src_np >= 0).all())

    # ------------------------------------------------------------------ setup
    def world_config(self, cfg, device: str):
        from chip.sim import WorldConfig

        self.device = device
        k = self._load_scenes(list(self.lib.scene_ids), self.scene_boxes)
        return WorldConfig(objects=self.object_assets, scene_boxes=k, self_collision=cfg.self_collision)

    def bind(self, env) -> None:
        self.env = env
        dev, n = env.device, env.num_envs
        self._slot_src = torch.as_tensor(self._src_np, device=dev)  # (C, M)
        self._obs_slot = torch.as_tensor(obs_slot_table(self._src_np, self.obs_objects), device=dev)  # (C, K)
        self._park = torch.as_tensor(env.sim.world.object_park_pose(), dtype=torch.float32, device=dev)  # (M, 7)
        self.track_ids = torch.as_tensor(g1.body_indices(g1.TRACKING_BODIES), device=dev)
        self.clip_ids = torch.zeros(n, dtype=torch.long, device=dev)
        self.times = torch.zeros(n, dtype=torch.float32, device=dev)
        self.present = torch.zeros(n, self.num_objects, dtype=torch.bool, device=dev)
        if self.num_objects and not self._mixed_presence:  # every clip has every object: activate them once
            env.sim.set_active_objects(
                torch.arange(n, device=dev), torch.ones(n, self.num_objects, dtype=torch.bool, device=dev)
            )
        if self.context_spec is not None:
            from chip.envs.tracking.context import ClipContext

            self.context = ClipContext(env, *self.context_spec)

    def _load_scenes(self, scene_ids: list[str], scene_boxes: int) -> int:
        """Furniture arrays per library scene (+ one empty row for clips without a scene); returns K slots."""
        self._scene_pos = self._scene_half = self._scene_yaw = self._scene_valid = None
        if not scene_ids:
            return 0
        from chip.assets.scenes import get_scene, to_arrays

        layouts = [get_scene(s) for s in scene_ids]
        k = scene_boxes or max(lay.num_boxes for lay in layouts)
        pos, half, yaw, valid = to_arrays(layouts, k)
        empty = lambda a: np.concatenate([a, np.zeros_like(a[:1])], 0)  # noqa: E731
        pos = np.concatenate([pos, np.broadcast_to([0.0, 0.0, -10.0], (1, k, 3))], 0)
        t = lambda a, dt=torch.float32: torch.as_tensor(a, dtype=dt, device=self.device)  # noqa: E731
        self._scene_pos, self._scene_half, self._scene_yaw = t(pos), t(empty(half)), t(empty(yaw))
        self._scene_valid = t(empty(valid), torch.bool)  # (S + 1, K)
        self._scene_half = torch.where(self._scene_valid[..., None], self._scene_half, 0.1)
        return k

    # ------------------------------------------------------------------ reference in world slots
    def objects_in_slots(self, frame, clip_ids: torch.Tensor):
        """Reference object state reordered into world slots: pos, quat, lin vel, ang vel, m, present."""
        src = self._slot_src[clip_ids]  # (E, M)
        present = src >= 0
        idx = src.clamp(min=0)
        if frame.object_pos.shape[1] == 0:  # library without objects: nothing to gather
            shape = (clip_ids.shape[0], self.num_objects)
            z3 = torch.zeros(shape + (3,), device=self.device)
            quat = torch.zeros(shape + (4,), device=self.device)
            quat[..., 0] = 1.0
            return z3, quat, z3, z3, present, present
        g = lambda x: torch.gather(x, 1, idx[..., None].expand(-1, -1, x.shape[-1]))  # noqa: E731
        active = torch.gather(frame.object_active, 1, idx) & present
        return (
            g(frame.object_pos),
            g(frame.object_quat),
            g(frame.object_lin_vel),
            g(frame.object_ang_vel),
            active,
            present,
        )

    def to_obs_slots(self, x: torch.Tensor, fill=0.0, identity_quat: bool = False) -> torch.Tensor:
        """World-slot values (N, M, ...) → the clip's own objects in observation slots (N, K, ...)."""
        obs = self._obs_slot[self.clip_ids]  # (N, K)
        n, k = obs.shape
        if x.shape[1] == 0:
            out = torch.full((n, k) + tuple(x.shape[2:]), fill, dtype=x.dtype, device=x.device)
        else:
            idx = obs.clamp(min=0).view(n, k, *([1] * (x.dim() - 2))).expand(n, k, *x.shape[2:])
            out = torch.gather(x, 1, idx)
        if identity_quat and x.shape[1] == 0:
            out[..., 0] = 1.0
        return out

    def obs_present(self) -> torch.Tensor:
        """(N, K) bool: the clip has a simulated object in observation slot k."""
        return self._obs_slot[self.clip_ids] >= 0

    # ------------------------------------------------------------------ robot and object state
    def tracked_state(self):
        sim, ids = self.env.sim, self.track_ids
        return sim.body_pos_w[:, ids], sim.body_quat_w[:, ids], sim.body_lin_vel_w[:, ids], sim.body_ang_vel_w[:, ids]

    def object_state(self):
        n = self.env.num_envs
        if self.num_objects == 0:
            z = torch.zeros(n, 0, 3, device=self.device)
            return z, torch.zeros(n, 0, 4, device=self.device), z, z
        s = self.env.sim
        return s.object_pos_w, s.object_quat_w, s.object_lin_vel_w, s.object_ang_vel_w

    # ------------------------------------------------------------------ command interface
    def resample(self, env_ids: torch.Tensor, clip_ids=None, times=None) -> dict[str, torch.Tensor]:
        """RSI of ``env_ids`` at ``clip_ids``/``times`` (default ``library.sample``); the state for ``sim.reset``."""
        env, sim = self.env, self.env.sim
        if clip_ids is None:
            clip_ids, times = self.lib.sample(env_ids.numel(), env.generator)
        clip_ids, times = clip_ids.to(self.device).long(), times.to(self.device).float()
        f = self.lib.query(clip_ids, times)
        self.clip_ids[env_ids] = clip_ids
        self.times[env_ids] = times
        if self._scene_pos is not None:
            s = torch.where(f.scene_index >= 0, f.scene_index, self._scene_pos.shape[0] - 1)
            sim.set_scene(env_ids, self._scene_pos[s], self._scene_half[s], self._scene_yaw[s], self._scene_valid[s])
        state = dict(
            root_pos=f.root_pos,
            root_quat=f.root_quat,
            joint_pos=f.joint_pos,
            root_lin_vel=f.root_lin_vel,
            root_ang_vel=f.root_ang_vel,
            joint_vel=f.joint_vel,
        )
        if self.num_objects:
            pos, quat, lin, ang, _, present = self.objects_in_slots(f, clip_ids)
            self.present[env_ids] = present
            if self._mixed_presence:
                sim.set_active_objects(env_ids, present)
            m = present[..., None]
            state.update(
                object_pos=torch.where(m, pos, self._park[:, :3]),
                object_quat=torch.where(m, quat, self._park[:, 3:]),
                object_lin_vel=lin * m,
                object_ang_vel=ang * m,
            )
        return state

    def advance(self, dt: float) -> None:
        self.times += dt

    def finished(self) -> torch.Tensor:
        return self.lib.is_finished(self.clip_ids, self.times)

    def next_target(self):
        """Reference frame at t + Δt (what the next action should reach); also kept as ``self.target_next``."""
        self.target_next = self.lib.query(self.clip_ids, self.times + self.env.dt)
        return self.target_next

    def compute_metrics(self, ref) -> None:
        """Tracking errors of the current state vs reference frame ``ref`` (the ``TrackingCommand`` properties).

        ``raw_errors`` (rewards), ``errors`` (NaN-free: terminations), ``object_active`` / ``object_present``
        (N, M), ``anchor_z`` / ``ref_anchor_z`` (N,); ``metrics``: the NaN-free errors as a dict plus
        ``object_mask`` (N, M) and ``body_pos_global`` (N, B), for logs and evaluation.
        """
        body_pos, body_quat, body_lin, body_ang = self.tracked_state()
        obj_pos, obj_quat, _, _ = self.object_state()
        r_pos, r_quat, _, _, r_active, r_present = self.objects_in_slots(ref, self.clip_ids)
        self.raw_errors = tracking_errors(
            body_pos,
            body_quat,
            body_lin,
            body_ang,
            ref.body_pos,
            ref.body_quat,
            ref.body_lin_vel,
            ref.body_ang_vel,
            obj_pos,
            obj_quat,
            r_pos,
            r_quat,
        )
        self.errors = self.raw_errors.nan_to_num()
        self.object_active, self.object_present = r_active, r_present  # (N, M)
        self.anchor_z, self.ref_anchor_z = body_pos[:, 0, 2], ref.body_pos[:, 0, 2]  # (N,)
        err = self.errors.as_dict()
        err["object_mask"] = r_active
        err["body_pos_global"] = torch.nan_to_num(torch.linalg.vector_norm(ref.body_pos - body_pos, dim=-1))
        self.metrics = err

    def metrics_log(self) -> dict[str, torch.Tensor]:
        err = self.metrics
        log = {
            f"Error/{k}": err[k].mean()
            for k in ("anchor_pos", "anchor_rot", "body_pos", "body_rot", "body_lin_vel", "body_ang_vel")
        }
        m = err["object_mask"]
        if m.shape[-1]:
            log["Error/object_pos"] = (err["object_pos"] * m).sum() / m.sum().clamp(min=1)
            log["Error/object_rot"] = (err["object_rot"] * m).sum() / m.sum().clamp(min=1)
        return log
