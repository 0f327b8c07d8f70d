"""Terms every G1 env shares (Stage I tracking, Stage II distillation, Stage III tasks): they read the env core
and the simulator, never the command's own state; the one exception is ``skill_context``, the prior's context
that a command offering it holds as ``command.context`` (``chip.envs.tracking.context.ClipContext`` for the
clips, ``chip.envs.tasks.context.TaskContext`` for a task). Plain functions, held by the config entries that
use them (``chip.envs.terms``).

Shapes: N envs, J = 29 joints, L = 30 robot bodies, C contact categories.
"""

from __future__ import annotations

import torch

from chip.envs.term_config import TermConfig
from chip.envs.tracking import observations as O
from chip.envs.tracking import rewards as R
from chip.robot import g1

J = g1.NUM_JOINTS


# ------------------------------------------------------------------ rewards (each (N,))
def action_rate(env) -> torch.Tensor:
    """P_Δu of the action just applied vs the previous one."""
    return R.action_rate_penalty(env.actions, env.last_actions)


def joint_limit(env) -> torch.Tensor:
    """P_lim of the joint positions vs the MJCF ranges."""
    return R.joint_limit_penalty(env.sim.joint_pos, env.joint_low, env.joint_high)


def undesired_contacts(env, threshold: float = 1.0) -> torch.Tensor:
    """P_contact: undesired bodies whose contact force (summed over the C categories, (N, L)) exceeds
    ``threshold`` N."""
    force = env.sim.contact_forces.sum(-1)  # (N, L)
    return R.undesired_contact_penalty(force, env.undesired_contact_bodies, threshold)


# ------------------------------------------------------------------ terminations (each (N,) bool)
def bad_world(env) -> torch.Tensor:
    """The simulator flagged the world, or its action was non-finite."""
    return env.failed


# ------------------------------------------------------------------ observations: the parts of s^prop
def projected_gravity(env) -> torch.Tensor:
    """R(q)ᵀ g (N, 3): the base orientation as gravity in the base frame."""
    return O.projected_gravity(env.sim.root_quat)


def base_lin_vel(env) -> torch.Tensor:
    """R(q)ᵀ v (N, 3): the base linear velocity in the base frame."""
    return O.in_base_frame(env.sim.root_quat, env.sim.root_lin_vel_w)


def base_ang_vel(env) -> torch.Tensor:
    """R(q)ᵀ ω (N, 3): the base angular velocity in the base frame."""
    return O.in_base_frame(env.sim.root_quat, env.sim.root_ang_vel_w)


def joint_pos(env) -> torch.Tensor:
    """q − q_default (N, J)."""
    return env.sim.joint_pos - env.default_joint_pos


def joint_vel(env) -> torch.Tensor:
    """q̇ (N, J)."""
    return env.sim.joint_vel


def last_action(env) -> torch.Tensor:
    """u_{t-1} (N, J): the action applied last."""
    return env.last_actions


# s^prop's parts in its order
PROPRIO_PARTS = (projected_gravity, base_lin_vel, base_ang_vel, joint_pos, joint_vel, last_action)


def proprio_terms() -> dict[str, TermConfig]:
    """The ``proprio`` group: s^prop (N, 9 + 3J) as its parts, each a term of its own name."""
    return {f.__name__: TermConfig(f) for f in PROPRIO_PARTS}


def proprio(env) -> torch.Tensor:
    """s^prop (N, 9 + 3J) as one frame, its parts concatenated: the term of the ``proprio_history`` group."""
    return torch.cat([f(env) for f in PROPRIO_PARTS], dim=-1)


def skill_context(env) -> torch.Tensor:
    """(N, C + M): the prior's context tokens and δ of each env (``command.context.packed()``,
    ``chip.context.packing``)."""
    return env.command.context.packed()


def skill_observations(history: int) -> dict[str, dict[str, TermConfig]]:
    """The groups a skill-token policy (and Stage II's prior) reads: ``proprio_history``, the last ``history``
    s^prop frames (the core's ``history_length`` of the one-frame ``proprio`` term: frame after frame, each
    frame all parts), and ``context``, the packed context."""
    return {
        "proprio_history": {"proprio": TermConfig(proprio, history_length=int(history))},
        "context": {"skill_context": TermConfig(skill_context)},
    }
