"""Stage-I terms registered by name: thin adapters from the env (core + ``MotionCommand``) to the pure
functions of ``rewards``, ``terminations`` and ``observations``. Shapes as there; K = ``cfg.obs_objects``."""

from __future__ import annotations

import torch

from chip.envs.terms import observation_term, reward_term, termination_term
from chip.envs.tracking import observations as O
from chip.envs.tracking import rewards as R
from chip.envs.tracking import terminations as T
from chip.robot import g1

B, J, L = len(g1.TRACKING_BODIES), g1.NUM_JOINTS, len(g1.BODY_NAMES)


# ------------------------------------------------------------------ rewards (each (N,))
def _kernel(name: str, body_mean: bool):
    def term(env, sigma: float) -> torch.Tensor:
        k = R.rbf(env.command.raw_errors[name], sigma)
        return k.mean(-1) if body_mean else k

    term.__name__ = name
    return reward_term(name)(term)


for _name, _mean in (("anchor_pos", False), ("anchor_rot", False), ("body_pos", True), ("body_rot", True),
                     ("body_lin_vel", True), ("body_ang_vel", True)):  # fmt: skip
    _kernel(_name, _mean)


@reward_term("object_pos")
def object_pos(env, sigma: float) -> torch.Tensor:
    return R.masked_mean(R.rbf(env.command.raw_errors["object_pos"], sigma), env.command.object_active)


@reward_term("object_rot")
def object_rot(env, sigma: float) -> torch.Tensor:
    return R.masked_mean(R.rbf(env.command.raw_errors["object_rot"], sigma), env.command.object_active)


@reward_term("action_rate")
def action_rate(env) -> torch.Tensor:
    return R.action_rate_penalty(env.actions, env.last_actions)


@reward_term("joint_limit")
def joint_limit(env) -> torch.Tensor:
    return R.joint_limit_penalty(env.sim.joint_pos, env.joint_low, env.joint_high)


@reward_term("undesired_contacts")
def undesired_contacts(env, threshold: float = 1.0) -> torch.Tensor:
    return R.undesired_contact_penalty(env.sim.contact_forces.sum(-1), env.undesired_contact_bodies, threshold)


# ------------------------------------------------------------------ terminations (each (N,) bool; threshold <= 0 disables)
def _never(env) -> torch.Tensor:
    return torch.zeros_like(env.failed, dtype=torch.bool)


@termination_term("anchor_height")
def anchor_height(env, threshold: float) -> torch.Tensor:
    if threshold <= 0:
        return _never(env)
    return T.anchor_height_exceeded(env.command.ref_anchor_z, env.command.anchor_z, threshold)


@termination_term("body_position")
def body_position(env, threshold: float) -> torch.Tensor:
    return T.body_position_exceeded(env.command.metrics["body_pos"], threshold) if threshold > 0 else _never(env)


@termination_term("object_position")
def object_position(env, threshold: float, when: str = "present") -> torch.Tensor:
    """``when="present"``: every object the clip has; ``"active"``: only where m_o = 1."""
    err = env.command.metrics["object_pos"]
    if threshold <= 0 or err.shape[-1] == 0:
        return _never(env)
    mask = env.command.object_present if when == "present" else env.command.object_active
    return T.object_position_exceeded(err, mask, threshold)


@termination_term("bad_world")
def bad_world(env) -> torch.Tensor:
    """The simulator flagged the world, or its action was non-finite."""
    return env.failed


# ------------------------------------------------------------------ observations
def _anchor(env):
    body_pos, body_quat, body_lin, body_ang = env.command.tracked_state()
    return body_pos, body_quat, body_lin, body_ang


@observation_term("proprio", size=lambda env: 9 + 3 * J)
def proprio(env) -> torch.Tensor:
    sim = env.sim
    return O.proprio_obs(sim.root_quat, sim.root_lin_vel_w, sim.root_ang_vel_w, sim.joint_pos, sim.joint_vel,
                         env.default_joint_pos, env.last_actions)  # fmt: skip


@observation_term("reference", size=lambda env: 15 * B + J)
def reference(env) -> torch.Tensor:
    body_pos, body_quat, _, _ = _anchor(env)
    ref = env.command.target_next
    return O.reference_obs(body_pos[:, 0], body_quat[:, 0], ref.body_pos, ref.body_quat, ref.body_lin_vel,
                           ref.body_ang_vel, ref.joint_pos, env.default_joint_pos)  # fmt: skip


@observation_term("object", size=lambda env: 22 * env.command.obs_objects)
def object_(env) -> torch.Tensor:
    c = env.command
    body_pos, body_quat, _, _ = _anchor(env)
    r_pos, r_quat, r_lin, _, r_active, _ = c.objects_in_slots(c.target_next, c.clip_ids)
    o_pos, o_quat, _, _ = c.object_state()
    s = c.to_obs_slots
    return O.object_obs(body_pos[:, 0], body_quat[:, 0], s(r_pos), s(r_quat, identity_quat=True), s(r_lin),
                        s(o_pos), s(o_quat, identity_quat=True), s(r_active, False), c.obs_present())  # fmt: skip


@observation_term("privileged", size=lambda env: 15 * B + 3 * B + 4 * L + 1 + 6 * env.command.obs_objects)
def privileged(env) -> torch.Tensor:
    c = env.command
    body_pos, body_quat, body_lin, body_ang = _anchor(env)
    ref = c.target_next
    aligned, _ = R.align_reference(body_pos[:, 0], body_quat[:, 0], ref.body_pos[:, 0], ref.body_quat[:, 0],
                                   ref.body_pos, ref.body_quat)  # fmt: skip
    _, _, o_lin, o_ang = c.object_state()
    return O.privileged_obs(body_pos, body_quat, body_lin, body_ang, aligned, env.sim.contact_forces,
                            c.to_obs_slots(o_lin), c.to_obs_slots(o_ang), c.obs_present())  # fmt: skip
