"""Stage-III terms registered by name: thin adapters from the env (core + ``TaskCommand``) to the pure functions
of ``rewards`` / ``observations``. Navigation terms count only in phase 0, relocation terms only in phase 1
(``TaskCommand``: the phase the step started in). Shared penalties reuse the Stage-I terms of the same name
(``action_rate``, ``joint_limit``, ``undesired_contacts``); ``proprio`` is Stage I's s^prop."""

from __future__ import annotations

import torch

import chip.envs.tracking.terms  # noqa: F401  (registers proprio, action_rate, joint_limit, undesired_contacts, bad_world)
from chip.envs.tasks import rewards as R
from chip.envs.tasks.command import NAV, RELOC
from chip.envs.tasks.observations import PRIVILEGED_DIM, privileged_obs
from chip.envs.terms import OBSERVATION_TERMS, observation_term, reward_term, termination_term


def _gate(env, phase: int) -> torch.Tensor:
    return (env.command.metrics["phase"] == phase).float()


# ------------------------------------------------------------------ navigation (phase 0)
@reward_term("nav_pos")
def nav_pos(env) -> torch.Tensor:
    m = env.command.metrics
    return _gate(env, NAV) * R.nav_position(m["d_nav"], env.command.nav_radius)


@reward_term("nav_improve")
def nav_improve(env) -> torch.Tensor:
    m = env.command.metrics
    return _gate(env, NAV) * R.improvement(m["d_nav_prev"], m["d_nav"], m["in_nav"])


@reward_term("nav_still")
def nav_still(env, sigma_v: float, sigma_q: float) -> torch.Tensor:
    m, sim = env.command.metrics, env.sim
    r = R.stillness(m["d_nav"], env.command.nav_radius, sim.root_lin_vel_w[:, :2], sim.joint_pos,
                    env.default_joint_pos, sigma_v, sigma_q)  # fmt: skip
    return _gate(env, NAV) * r


@reward_term("nav_collision")
def nav_collision(env, threshold: float = 1.0, margin: float = 0.02) -> torch.Tensor:
    c = env.command
    intersect = R.points_in_boxes(env.sim.body_pos_w, c.box_pos, c.box_half, c.box_yaw, c.box_valid, margin)
    return _gate(env, NAV) * R.scene_collision(c.metrics["scene_force"], env.undesired_contact_bodies, intersect,
                                               threshold)  # fmt: skip


@reward_term("nav_root_velocity")
def nav_root_velocity(env, threshold: float) -> torch.Tensor:
    return _gate(env, NAV) * R.excessive_velocity(env.sim.root_lin_vel_w, threshold)


@reward_term("nav_success")
def nav_success(env) -> torch.Tensor:
    return env.command.metrics["nav_success"].float()  # already phase-0 only, once per episode


@reward_term("nav_failure")
def nav_failure(env) -> torch.Tensor:
    return _gate(env, NAV) * env.command.metrics["fallen"].float()


# ------------------------------------------------------------------ relocation (phase 1)
@reward_term("reloc_target")
def reloc_target(env) -> torch.Tensor:
    return _gate(env, RELOC) * R.object_target(env.command.metrics["d_obj"])


@reward_term("reloc_improve")
def reloc_improve(env) -> torch.Tensor:
    m = env.command.metrics
    return _gate(env, RELOC) * R.improvement(m["d_obj_prev"], m["d_obj"])


@reward_term("reloc_success")
def reloc_success(env) -> torch.Tensor:
    return env.command.metrics["reloc_success"].float()


@reward_term("reloc_failure")
def reloc_failure(env) -> torch.Tensor:
    return _gate(env, RELOC) * env.command.metrics["fallen"].float()


# ------------------------------------------------------------------ shared
@reward_term("energy")
def energy(env) -> torch.Tensor:
    sim, c = env.sim, env.command
    tau = R.pd_torque(sim.ctrl, sim.joint_pos, sim.joint_vel, c.kp, c.kd, c.effort)
    return R.energy(tau, sim.joint_vel)


# ------------------------------------------------------------------ terminations
@termination_term("fall")
def fall(env) -> torch.Tensor:
    return env.command.metrics["fallen"]


@termination_term("reloc_done")
def reloc_done(env) -> torch.Tensor:
    """Relocation success: the object held within the success radius for ``hold_s`` (a success termination)."""
    return env.command.metrics["reloc_success"]


# ------------------------------------------------------------------ observations
@observation_term("task_privileged", size=lambda env: PRIVILEGED_DIM)
def task_privileged(env) -> torch.Tensor:
    sim, c = env.sim, env.command
    obj_pos, obj_quat = c.object_pose()
    if c.uses_objects:
        i = c.object_index.clamp(min=0)
        obj_vel = sim.object_lin_vel_w[torch.arange(env.num_envs, device=env.device), i]
    else:
        obj_vel = torch.zeros_like(obj_pos)
    return privileged_obs(sim.root_pos, sim.root_quat, sim.root_lin_vel_w, sim.root_ang_vel_w,
                          sim.joint_pos - env.default_joint_pos, sim.joint_vel, sim.body_pos_w,
                          sim.contact_forces[..., 1], obj_pos, obj_quat, obj_vel, c.object_index >= 0, c.phase)  # fmt: skip


@observation_term("task_goal", size=lambda env: 10)
def task_goal(env) -> torch.Tensor:
    return env.command.goal_tensor()


@observation_term("task_height", size=lambda env: env.sim.heights[0].numel())
def task_height(env) -> torch.Tensor:
    return env.sim.heightmap().reshape(env.num_envs, -1)


# ------------------------------------------------------------------ the skill-token policy's groups
@observation_term("proprio_history", size=lambda env, length: length * OBSERVATION_TERMS["proprio"].size(env))
def proprio_history(env, length: int) -> torch.Tensor:
    """(N, length · P): the last ``length`` s^prop frames, oldest first, the current one last (``FrameHistory``)."""
    frame = OBSERVATION_TERMS["proprio"].func(env)
    return env.command.frame_history(length)(frame, env.episode_length_buf)


@observation_term("skill_context", size=lambda env: env.command.context.width)
def skill_context(env) -> torch.Tensor:
    """(N, C + M): the prior's context tokens of each env's phase and δ (``TaskContext.packed``)."""
    return env.command.context.packed()
