"""Stage-I motion-tracking environment: N G1 worlds imitating clips of one expert's motion library.

One control step (50 Hz): PD targets ``q_default + s·(τ_max/k_p)·u`` (``chip.envs.actions``) → ``sim.step()`` (4 physics steps) →
advance the clip time → reward r^E and kinematic early termination against the reference frame at the new
time → reference-state initialisation (RSI) of the finished worlds → observations with the *next* reference
frame. Everything is batched over worlds; the only host sync per step is the index list of worlds to reset.

Objects: the world holds one free body per object asset used by the expert's clips; a world whose clip has no
object in a slot parks it (``Simulator.set_active_objects``). Scenes: clips with a scene run in worlds whose
furniture slots hold that scene (``Simulator.set_scene``), set at every reset. Contact history H for
P_contact: the 4 physics substeps of the control step (the simulator reports the max over the substeps).
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from chip.envs import actions as A
from chip.envs.tracking import observations as O
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.rewards import TERM_NAMES, align_reference, tracking_terms, weighted_reward
from chip.envs.tracking.terminations import early_terminations, time_outs
from chip.robot import g1
from chip.utils.cuda_graph import GraphedFn

OBS_GROUPS = ("proprio", "reference", "object", "privileged")
ACTOR_GROUPS = ["proprio", "reference", "object"]
CRITIC_GROUPS = ["proprio", "reference", "object", "privileged"]
OBS_CLIP = 100.0  # observations are clamped to ±OBS_CLIP (guards the normaliser against outliers)
# actions are clamped to ±ACTION_CLIP: twice the tanh mean's range, so only exploration noise is ever cut
ACTION_CLIP = 2.0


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


class TrackingEnv(VecEnv):
    """Batched Stage-I tracking env (rsl-rl ``VecEnv``); observation groups ``OBS_GROUPS``."""

    def __init__(self, cfg: TrackingEnvConfig, library, num_envs: int, device: str = "cpu", seed: int = 0):
        from chip.sim import Simulator, WorldConfig, build_world

        if cfg.termination.object_position_when not in ("present", "active"):
            raise ValueError(f"env.termination.object_position_when={cfg.termination.object_position_when!r}; "
                             "expected 'present' or 'active'")  # fmt: skip
        if not cfg.action_scale > 0:
            raise ValueError(f"env.action_scale must be > 0 (PD offset per unit action in τ_max/k_p), got {cfg.action_scale}")
        self.cfg = cfg
        self.lib = library
        self.num_envs = num_envs
        self.device = device
        self.num_actions = g1.NUM_JOINTS
        self.generator = torch.Generator(device=device).manual_seed(seed)

        # objects and scenes of this expert's clips
        self.object_assets, src = object_slot_table(library.clip_object_assets, max(library.max_objects, 0))
        self.num_objects = len(self.object_assets)
        self._slot_src = torch.as_tensor(src, device=device)  # (C, M)
        present = src >= 0
        self._mixed_presence = bool(self.num_objects) and not bool(present.all())
        scene_boxes = self._load_scenes(list(library.scene_ids), cfg.scene_boxes)
        world = build_world(
            WorldConfig(objects=self.object_assets, scene_boxes=scene_boxes, self_collision=cfg.self_collision)
        )
        self.sim = Simulator(world, num_worlds=num_envs, device=device, decimation=cfg.decimation)
        self.dt = float(self.sim.dt)
        self.max_episode_length = int(round(cfg.episode_length_s / self.dt))
        self._park = torch.as_tensor(world.object_park_pose(), dtype=torch.float32, device=device)  # (M, 7)

        # robot constants
        f32 = dict(dtype=torch.float32, device=device)
        self.default_joint_pos = torch.as_tensor(g1.DEFAULT_JOINT_POS, **f32)
        self.action_scale = cfg.action_scale * torch.as_tensor(g1.EFFORT_RANGE, **f32)  # (J,)
        jnt = [world.model.joint(n).id for n in g1.JOINT_NAMES]
        self.joint_low = torch.as_tensor(world.model.jnt_range[jnt, 0], **f32)
        self.joint_high = torch.as_tensor(world.model.jnt_range[jnt, 1], **f32)
        self.track_ids = torch.as_tensor(g1.body_indices(g1.TRACKING_BODIES), device=device)
        allowed = set(g1.ALLOWED_CONTACT_BODIES)
        self.undesired = torch.tensor([b not in allowed for b in g1.BODY_NAMES], device=device)
        self.weights = cfg.reward.weights()

        # per-env state
        n = num_envs
        self.clip_ids = torch.zeros(n, dtype=torch.long, device=device)
        self.times = torch.zeros(n, **f32)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=device)
        self.actions = torch.zeros(n, self.num_actions, **f32)
        self.last_actions = torch.zeros(n, self.num_actions, **f32)
        self.bad_actions = torch.zeros(n, dtype=torch.bool, device=device)
        self._bad_action_count = torch.zeros((), dtype=torch.long, device=device)
        self.present = torch.zeros(n, self.num_objects, dtype=torch.bool, device=device)
        self._steps = 0
        self._failure_log: dict[str, float] = {}
        self.extras: dict = {"log": {}}
        self._log_names: list[str] = []
        # the per-step tensor work (reward/termination, next reference + observations) as two CUDA graphs
        self._graph_post = GraphedFn(self._post_step, device, enabled=cfg.cuda_graph)
        self._graph_next = GraphedFn(self._next_step, device, enabled=cfg.cuda_graph)
        if self.num_objects and not self._mixed_presence:  # every clip has every object: activate them once
            self.sim.set_active_objects(torch.arange(n, device=device),
                                        torch.ones(n, self.num_objects, dtype=torch.bool, device=device))  # fmt: skip
        self.reset_envs(torch.arange(n, device=device))
        self._refresh()

    # ------------------------------------------------------------------ setup helpers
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

    # ------------------------------------------------------------------ reference frames
    def _objects_in_slots(self, frame, clip_ids: torch.Tensor):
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
        return (g(frame.object_pos), g(frame.object_quat), g(frame.object_lin_vel), g(frame.object_ang_vel),
                active, present)  # fmt: skip

    def _next_step(self):
        """Reference frame at t + Δt for every env (what the next action should reach) and the observations."""
        ref = self.lib.query(self.clip_ids, self.times + self.dt)
        return ref, self._compute_obs(ref)

    def _refresh(self) -> None:
        self._ref_next, groups = self._graph_next()
        # the graph's outputs are overwritten by its next replay: the caller gets its own copies (rsl-rl keeps
        # the observation of act() and stores it only after the next env.step())
        self._obs = TensorDict({k: v.clone() for k, v in groups.items()}, batch_size=[self.num_envs],
                               device=self.device)  # fmt: skip

    # ------------------------------------------------------------------ reset (RSI)
    def reset_envs(self, env_ids: torch.Tensor, clip_ids=None, times=None) -> None:
        """Reference-state initialisation of ``env_ids``: robot, objects and scene set to a library frame.

        ``clip_ids``/``times`` default to ``library.sample`` (source weights, uniform start time).
        """
        e = env_ids.numel()
        if e == 0:
            return
        if clip_ids is None:
            clip_ids, times = self.lib.sample(e, self.generator)
        clip_ids, times = clip_ids.to(self.device).long(), times.to(self.device).float()
        f = self.lib.query(clip_ids, times)
        self.clip_ids[env_ids] = clip_ids
        self.times[env_ids] = times
        self.episode_length_buf[env_ids] = 0
        self.actions[env_ids] = 0.0
        self.last_actions[env_ids] = 0.0
        if self._scene_pos is not None:
            s = torch.where(f.scene_index >= 0, f.scene_index, self._scene_pos.shape[0] - 1)
            self.sim.set_scene(env_ids, self._scene_pos[s], self._scene_half[s], self._scene_yaw[s],
                               self._scene_valid[s])  # fmt: skip
        obj = {}
        if self.num_objects:
            pos, quat, lin, ang, _, present = self._objects_in_slots(f, clip_ids)
            self.present[env_ids] = present
            if self._mixed_presence:
                self.sim.set_active_objects(env_ids, present)
            m = present[..., None]
            obj = dict(
                object_pos=torch.where(m, pos, self._park[:, :3]),
                object_quat=torch.where(m, quat, self._park[:, 3:]),
                object_lin_vel=lin * m,
                object_ang_vel=ang * m,
            )
        self.sim.reset(env_ids, root_pos=f.root_pos, root_quat=f.root_quat, joint_pos=f.joint_pos,
                       root_lin_vel=f.root_lin_vel, root_ang_vel=f.root_ang_vel, joint_vel=f.joint_vel,
                       **obj)  # fmt: skip

    def reset_to(self, env_ids: torch.Tensor, clip_ids: torch.Tensor, times: torch.Tensor) -> TensorDict:
        """Start ``env_ids`` at given clips and times (evaluation); returns the new observations."""
        self.reset_envs(env_ids, clip_ids, times)
        self._refresh()
        return self._obs

    # ------------------------------------------------------------------ robot state
    def _tracked_state(self):
        sim, ids = self.sim, self.track_ids
        return sim.body_pos_w[:, ids], sim.body_quat_w[:, ids], sim.body_lin_vel_w[:, ids], sim.body_ang_vel_w[:, ids]

    def _object_state(self):
        if self.num_objects == 0:
            z = torch.zeros(self.num_envs, 0, 3, device=self.device)
            return z, torch.zeros(self.num_envs, 0, 4, device=self.device), z, z
        s = self.sim
        return s.object_pos_w, s.object_quat_w, s.object_lin_vel_w, s.object_ang_vel_w

    # ------------------------------------------------------------------ actions
    def targets_from_actions(self, u: torch.Tensor) -> torch.Tensor:
        """PD targets (N, J) of actions ``u`` (N, J)."""
        return A.pd_targets(u, self.default_joint_pos, self.action_scale)

    def actions_for_targets(self, q: torch.Tensor) -> torch.Tensor:
        """The actions (N, J) whose PD targets are ``q`` (N, J)."""
        return A.actions_for_targets(q, self.default_joint_pos, self.action_scale)

    # ------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """One control step. Everything returned belongs to the caller (copies, never overwritten later).

        A world given a non-finite action holds its default pose this step, then ends its episode as a
        ``bad_world`` (counted in ``Sim/failures_nonfinite_action``).
        """
        actions = actions.detach()
        self.bad_actions.copy_(~torch.isfinite(actions).all(-1))
        self.actions.copy_(torch.nan_to_num(actions, nan=0.0, posinf=0.0, neginf=0.0).clamp(-ACTION_CLIP, ACTION_CLIP))
        self.actions.masked_fill_(self.bad_actions[:, None], 0.0)
        self._bad_action_count += self.bad_actions.sum()
        self.sim.ctrl.copy_(self.targets_from_actions(self.actions))
        self.sim.step()
        self.times += self.dt
        self.episode_length_buf += 1
        self._steps += 1

        out = self._graph_post()  # reward and terminations against the reference at the new time
        self.last_reasons, self.last_terminated, self.last_time_outs = out["reasons"], out["terminated"], out["truncated"]
        self.last_errors = out["err"]  # per-env errors of this step (before any reset), for evaluation
        log_values = out["log"].clone()  # the logger keeps the step's values: detach them from the graph
        log = dict(zip(self._log_names, log_values.unbind(0)))
        if self._steps % max(self.cfg.failure_log_interval, 1) == 0:  # reading the counts syncs the device
            self._failure_log = {f"Sim/failures_{k}": float(v) for k, v in self.sim.failure_counts.items()}
            self._failure_log.update({f"Sim/limit_{k}": float(v) for k, v in self.sim.solver_limit_counts.items()})
            self._failure_log["Sim/failures_nonfinite_action"] = float(self._bad_action_count)
        log.update(self._failure_log)
        reward, dones, truncated = out["reward"].clone(), out["dones"].clone(), out["truncated"].clone()
        self.extras = {"time_outs": truncated, "log": log}
        self.last_actions.copy_(self.actions)

        env_ids = dones.nonzero().squeeze(-1)  # the one host sync per step
        if env_ids.numel():
            self.reset_envs(env_ids)
        self._refresh()
        return self._obs, reward, dones, self.extras

    def _post_step(self) -> dict:
        """Reward, terminations, time-outs and the stacked log values of the step just simulated."""
        reward, terms, err, reasons = self._reward_and_terminations(self._ref_next)
        terminated = torch.stack(list(reasons.values())).any(0)
        truncated = time_outs(self.lib.is_finished(self.clip_ids, self.times), self.episode_length_buf,
                              self.max_episode_length) & ~terminated  # fmt: skip
        log = self._log(terms, err, reasons, terminated, truncated)
        self._log_names = list(log)
        return {"reward": reward, "terminated": terminated, "truncated": truncated, "dones": terminated | truncated,
                "reasons": reasons, "err": err, "log": torch.stack(list(log.values()))}  # fmt: skip

    # ------------------------------------------------------------------ terms
    def _reward_and_terminations(self, ref):
        body_pos, body_quat, body_lin, body_ang = self._tracked_state()
        obj_pos, obj_quat, _, _ = self._object_state()
        r_pos, r_quat, _, _, r_active, r_present = self._objects_in_slots(ref, self.clip_ids)
        terms, err = tracking_terms(
            cfg=self.cfg.reward,
            body_pos=body_pos, body_quat=body_quat, body_lin_vel=body_lin, body_ang_vel=body_ang,
            ref_body_pos=ref.body_pos, ref_body_quat=ref.body_quat,
            ref_body_lin_vel=ref.body_lin_vel, ref_body_ang_vel=ref.body_ang_vel,
            obj_pos=obj_pos, obj_quat=obj_quat, ref_obj_pos=r_pos, ref_obj_quat=r_quat, obj_mask=r_active,
            action=self.actions, last_action=self.last_actions,
            joint_pos=self.sim.joint_pos, joint_low=self.joint_low, joint_high=self.joint_high,
            contact_force=self.sim.contact_forces.sum(-1), undesired=self.undesired,
        )  # fmt: skip
        reward, contrib = weighted_reward(terms, self.weights, self.dt)
        # a bad world's kinematics are from the failed substep (NaN/garbage): no reward, finite logs
        bad = self.sim.bad_worlds | self.bad_actions
        reward = torch.where(bad, 0.0, torch.nan_to_num(reward))
        contrib = {k: torch.where(bad, 0.0, torch.nan_to_num(v)) for k, v in contrib.items()}
        err = {k: torch.nan_to_num(v) for k, v in err.items()}
        obj_checked = r_present if self.cfg.termination.object_position_when == "present" else r_active
        reasons = early_terminations(self.cfg.termination, ref.body_pos[:, 0, 2], body_pos[:, 0, 2],
                                     err["body_pos"], err["object_pos"], obj_checked, bad)  # fmt: skip
        err["object_mask"] = r_active
        err["body_pos_global"] = torch.nan_to_num(torch.linalg.vector_norm(ref.body_pos - body_pos, dim=-1))
        return reward, contrib, err, reasons

    def _compute_obs(self, ref) -> dict[str, torch.Tensor]:
        sim = self.sim
        body_pos, body_quat, body_lin, body_ang = self._tracked_state()
        anchor_pos, anchor_quat = body_pos[:, 0], body_quat[:, 0]
        proprio = O.proprio_obs(sim.root_quat, sim.root_lin_vel_w, sim.root_ang_vel_w, sim.joint_pos,
                                sim.joint_vel, self.default_joint_pos, self.last_actions)  # fmt: skip
        reference = O.reference_obs(anchor_pos, anchor_quat, ref.body_pos, ref.body_quat, ref.body_lin_vel,
                                    ref.body_ang_vel, ref.joint_pos, self.default_joint_pos)  # fmt: skip
        k = self.cfg.obs_objects
        r_pos, r_quat, r_lin, _, r_active, present = self._objects_in_slots(ref, self.clip_ids)
        o_pos, o_quat, o_lin, o_ang = self._object_state()
        pad = lambda x, fill=0.0: _pad_slots(x, k, fill)  # noqa: E731
        present_k = pad(present, False)
        obj = O.object_obs(anchor_pos, anchor_quat, pad(r_pos), _pad_quat(r_quat, k), pad(r_lin), pad(o_pos),
                           _pad_quat(o_quat, k), pad(r_active, False), present_k)  # fmt: skip
        aligned, _ = align_reference(anchor_pos, anchor_quat, ref.body_pos[:, 0], ref.body_quat[:, 0],
                                     ref.body_pos, ref.body_quat)  # fmt: skip
        priv = O.privileged_obs(body_pos, body_quat, body_lin, body_ang, aligned, sim.contact_forces,
                                pad(o_lin), pad(o_ang), present_k)  # fmt: skip
        groups = {"proprio": proprio, "reference": reference, "object": obj, "privileged": priv}
        return {k: torch.nan_to_num(v).clamp(-OBS_CLIP, OBS_CLIP) for k, v in groups.items()}

    # ------------------------------------------------------------------ logging
    def _log(self, contrib, err, reasons, terminated, truncated) -> dict[str, torch.Tensor]:
        log = {f"Reward/{k}": contrib[k].mean() for k in TERM_NAMES}
        m = err["object_mask"]
        log.update({
            "Error/anchor_pos": err["anchor_pos"].mean(),
            "Error/anchor_rot": err["anchor_rot"].mean(),
            "Error/body_pos": err["body_pos"].mean(),
            "Error/body_rot": err["body_rot"].mean(),
            "Error/body_lin_vel": err["body_lin_vel"].mean(),
            "Error/body_ang_vel": err["body_ang_vel"].mean(),
        })  # fmt: skip
        if m.shape[-1]:
            log["Error/object_pos"] = (err["object_pos"] * m).sum() / m.sum().clamp(min=1)
            log["Error/object_rot"] = (err["object_rot"] * m).sum() / m.sum().clamp(min=1)
        log.update({f"Termination/{k}": v.float().mean() for k, v in reasons.items()})
        log["Termination/any"] = terminated.float().mean()
        log["Termination/time_out"] = truncated.float().mean()
        return log


def _pad_slots(x: torch.Tensor, k: int, fill) -> torch.Tensor:
    """Truncate or pad the slot axis 1 of ``x (N, M, ...)`` to ``k`` slots."""
    m = x.shape[1]
    if m >= k:
        return x[:, :k]
    pad = torch.full((x.shape[0], k - m) + tuple(x.shape[2:]), fill, dtype=x.dtype, device=x.device)
    return torch.cat((x, pad), 1)


def _pad_quat(q: torch.Tensor, k: int) -> torch.Tensor:
    """``_pad_slots`` for quaternions (N, M, 4): padded slots get the identity."""
    out = _pad_slots(q, k, 0.0)
    if q.shape[1] < k:
        out[:, q.shape[1] :, 0] = 1.0
    return out
