"""Stage-III terms: thin adapters from the env (core + a ``TaskCommand``) to the pure functions of ``rewards`` /
``observations``. They read the command's typed ``GoalCommand`` properties (``chip.envs.commands.base``), never
its ``metrics`` dict. Navigation terms count only in phase 0, relocation terms only in phase 1 (``step_phase``:
the phase the step started in). Shared penalties are the common terms of the same name (``action_rate``,
``joint_limit``, ``undesired_contacts``; ``chip.envs.common_terms``); the policy's s^prop history is the common
``proprio`` term with the core's ``history_length``. Plain functions, held by the config entries of
``chip.envs.tasks.config`` and the task configs (as ``"chip.envs.tasks.terms:<name>"``)."""

from __future__ import annotations

import torch

from chip.envs.tasks import rewards as R
from chip.envs.tasks.command import NAV, RELOC
from chip.envs.tasks.observations import privileged_obs


def _gate(env, phase: int) -> torch.Tensor:
    return (env.command.step_phase == phase).float()


# ------------------------------------------------------------------ navigation (phase 0)
def nav_pos(env) -> torch.Tensor:
    c = env.command
    return _gate(env, NAV) * R.nav_position(c.nav_distance, c.nav_radius)


def nav_improve(env) -> torch.Tensor:
    c = env.command
    return _gate(env, NAV) * R.improvement(c.nav_distance_prev, c.nav_distance, c.in_nav_region)


def nav_still(env, sigma_v: float, sigma_q: float) -> torch.Tensor:
    c, sim = env.command, env.sim
    r = R.stillness(
        c.nav_distance, c.nav_radius, sim.root_lin_vel_w[:, :2], sim.joint_pos, env.default_joint_pos, sigma_v, sigma_q
    )
    return _gate(env, NAV) * r


def nav_collision(env, threshold: float = 1.0, margin: float = 0.02) -> torch.Tensor:
    c = env.command
    intersect = R.points_in_boxes(env.sim.body_pos_w, c.box_pos, c.box_half, c.box_yaw, c.box_valid, margin)
    return _gate(env, NAV) * R.scene_collision(c.scene_force, env.undesired_contact_bodies, intersect, threshold)


def nav_root_velocity(env, threshold: float) -> torch.Tensor:
    return _gate(env, NAV) * R.excessive_velocity(env.sim.root_lin_vel_w, threshold)


def nav_success(env) -> torch.Tensor:
    return env.command.nav_success.float()  # already phase-0 only, once per episode


def nav_failure(env) -> torch.Tensor:
    return _gate(env, NAV) * env.command.fallen.float()


# ------------------------------------------------------------------ relocation (phase 1)
def reloc_target(env) -> torch.Tensor:
    return _gate(env, RELOC) * R.object_target(env.command.object_distance)


def reloc_improve(env) -> torch.Tensor:
    c = env.command
    return _gate(env, RELOC) * R.improvement(c.object_distance_prev, c.object_distance)


def reloc_success(env) -> torch.Tensor:
    return env.command.reloc_success.float()


def reloc_failure(env) -> torch.Tensor:
    return _gate(env, RELOC) * env.command.fallen.float()


# ------------------------------------------------------------------ shared
def energy(env) -> torch.Tensor:
    sim, c = env.sim, env.command
    tau = R.pd_torque(sim.ctrl, sim.joint_pos, sim.joint_vel, c.kp, c.kd, c.effort)
    return R.energy(tau, sim.joint_vel)


# ------------------------------------------------------------------ terminations
def fall(env) -> torch.Tensor:
    return env.command.fallen


def reloc_done(env) -> torch.Tensor:
    """Relocation success: the object held within the success radius for ``hold_s`` (a success termination)."""
    return env.command.reloc_success


# ------------------------------------------------------------------ observations
def task_privileged(env) -> torch.Tensor:
    sim, c = env.sim, env.command
    obj_pos, obj_quat = c.object_pose()
    if c.uses_objects:
        i = c.object_index.clamp(min=0)
        obj_vel = sim.object_lin_vel_w[torch.arange(env.num_envs, device=env.device), i]
    else:
        obj_vel = torch.zeros_like(obj_pos)
    return privileged_obs(
        sim.root_pos,
        sim.root_quat,
        sim.root_lin_vel_w,
        sim.root_ang_vel_w,
        sim.joint_pos - env.default_joint_pos,
        sim.joint_vel,
        sim.body_pos_w,
        sim.contact_forces[..., 1],
        obj_pos,
        obj_quat,
        obj_vel,
        c.object_index >= 0,
        c.phase,
    )


def task_goal(env) -> torch.Tensor:
    """The command's goal tensor of this refresh (the same tensor the policy's context reads)."""
    return env.command.goal


def task_height(env) -> torch.Tensor:
    return env.heightmap().reshape(env.num_envs, -1)
