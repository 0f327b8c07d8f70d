"""Stage-I terms: thin adapters from the env (core + a ``TrackingCommand``'s typed properties) to the pure
functions of ``rewards``, ``terminations`` and ``observations``. Plain functions, held by the config entries
of ``chip.envs.tracking.config`` (the shared ones are ``chip.envs.common_terms``).
Shapes as there; K = ``command.obs_objects``."""

from __future__ import annotations

import torch

from chip.envs.commands.base import TrackingCommand
from chip.envs.tracking import observations as O
from chip.envs.tracking import rewards as R
from chip.envs.tracking import terminations as T
from chip.robot import g1
from chip.utils.rotations import yaw_quat

B, J, L = len(g1.TRACKING_BODIES), g1.NUM_JOINTS, len(g1.BODY_NAMES)


def _command(env) -> TrackingCommand:
    return env.command


# ------------------------------------------------------------------ rewards (each (N,))
def anchor_pos(env, sigma: float) -> torch.Tensor:
    """r_a^p = K_σ(||p_a* - p_a||)."""
    return R.rbf(_command(env).raw_errors.anchor_pos, sigma)


def anchor_rot(env, sigma: float) -> torch.Tensor:
    """r_a^R = K_σ(d_R(q_a*, q_a))."""
    return R.rbf(_command(env).raw_errors.anchor_rot, sigma)


def body_pos(env, sigma: float) -> torch.Tensor:
    """r_B^p = mean_b K_σ(e_b^p) after the reference alignment."""
    return R.rbf(_command(env).raw_errors.body_pos, sigma).mean(-1)


def body_rot(env, sigma: float) -> torch.Tensor:
    """r_B^R = mean_b K_σ(e_b^R) after the reference alignment."""
    return R.rbf(_command(env).raw_errors.body_rot, sigma).mean(-1)


def body_lin_vel(env, sigma: float) -> torch.Tensor:
    """r_B^v = mean_b K_σ(e_b^v), global velocities."""
    return R.rbf(_command(env).raw_errors.body_lin_vel, sigma).mean(-1)


def body_ang_vel(env, sigma: float) -> torch.Tensor:
    """r_B^ω = mean_b K_σ(e_b^ω), global velocities."""
    return R.rbf(_command(env).raw_errors.body_ang_vel, sigma).mean(-1)


def object_pos(env, sigma: float) -> torch.Tensor:
    """r_O^p = masked mean over the active object slots of K_σ(e_o^p)."""
    c = _command(env)
    return R.masked_mean(R.rbf(c.raw_errors.object_pos, sigma), c.object_active)


def object_rot(env, sigma: float) -> torch.Tensor:
    """r_O^R = masked mean over the active object slots of K_σ(e_o^R)."""
    c = _command(env)
    return R.masked_mean(R.rbf(c.raw_errors.object_rot, sigma), c.object_active)


# -------------------------------------------------------------- terminations (each (N,) bool; threshold <= 0 disables)
def _never(env) -> torch.Tensor:
    return torch.zeros_like(env.failed, dtype=torch.bool)


def anchor_height(env, threshold: float) -> torch.Tensor:
    if threshold <= 0:
        return _never(env)
    c = _command(env)
    return T.anchor_height_exceeded(c.ref_anchor_z, c.anchor_z, threshold)


def body_position(env, threshold: float) -> torch.Tensor:
    return T.body_position_exceeded(_command(env).errors.body_pos, threshold) if threshold > 0 else _never(env)


def object_position(env, threshold: float, when: str = "present") -> torch.Tensor:
    """``when="present"``: every object the clip has; ``"active"``: only where m_o = 1."""
    c = _command(env)
    err = c.errors.object_pos
    if threshold <= 0 or err.shape[-1] == 0:
        return _never(env)
    mask = c.object_present if when == "present" else c.object_active
    return T.object_position_exceeded(err, mask, threshold)


# ------------------------------------------------------------------ observations: the parts of the reference
def _heading(env) -> tuple[torch.Tensor, torch.Tensor]:
    """The current pelvis position (N, 3) and heading q_h = Yaw(q_pelvis) (N, 4)."""
    body_pos, body_quat, _, _ = _command(env).tracked_state()
    return body_pos[:, 0], yaw_quat(body_quat[:, 0])


def ref_body_pos(env) -> torch.Tensor:
    """The next reference frame's tracked body positions in the heading frame (N, 3B)."""
    anchor, qh = _heading(env)
    return O.points_in_heading(anchor, qh, _command(env).target_next.body_pos)


def ref_body_rot6(env) -> torch.Tensor:
    """... their orientations relative to the heading, 6-D (N, 6B)."""
    return O.rot6_in_heading(_heading(env)[1], _command(env).target_next.body_quat)


def ref_body_lin_vel(env) -> torch.Tensor:
    """... their linear velocities in the heading frame (N, 3B)."""
    return O.vectors_in_heading(_heading(env)[1], _command(env).target_next.body_lin_vel)


def ref_body_ang_vel(env) -> torch.Tensor:
    """... their angular velocities in the heading frame (N, 3B)."""
    return O.vectors_in_heading(_heading(env)[1], _command(env).target_next.body_ang_vel)


def ref_joint_pos(env) -> torch.Tensor:
    """The next reference frame's joint positions − default (N, J)."""
    return _command(env).target_next.joint_pos - env.default_joint_pos


REFERENCE_PARTS = (ref_body_pos, ref_body_rot6, ref_body_lin_vel, ref_body_ang_vel, ref_joint_pos)


# ------------------------------------------------------------------ observations: one term each


def object_(env) -> torch.Tensor:
    c = _command(env)
    body_pos, body_quat, _, _ = c.tracked_state()
    r_pos, r_quat, r_lin, _, r_active, _ = c.objects_in_slots(c.target_next, c.clip_ids)
    o_pos, o_quat, _, _ = c.object_state()
    s = c.to_obs_slots
    return O.object_obs(
        body_pos[:, 0],
        body_quat[:, 0],
        s(r_pos),
        s(r_quat, identity_quat=True),
        s(r_lin),
        s(o_pos),
        s(o_quat, identity_quat=True),
        s(r_active, False),
        c.obs_present(),
    )


def privileged(env) -> torch.Tensor:
    c = _command(env)
    body_pos, body_quat, body_lin, body_ang = c.tracked_state()
    ref = c.target_next
    aligned, _ = R.align_reference(
        body_pos[:, 0], body_quat[:, 0], ref.body_pos[:, 0], ref.body_quat[:, 0], ref.body_pos, ref.body_quat
    )
    _, _, o_lin, o_ang = c.object_state()
    return O.privileged_obs(
        body_pos,
        body_quat,
        body_lin,
        body_ang,
        aligned,
        env.sim.contact_forces,
        c.to_obs_slots(o_lin),
        c.to_obs_slots(o_ang),
        c.obs_present(),
    )
