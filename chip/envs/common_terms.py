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
    """P_contact: undesired bodies whose contact force (summed over the C categories, (N, L)) exceeds ``threshold`` N."""
    return R.undesired_contact_penalty(env.sim.contact_forces.sum(-1), env.undesired_contact_bodies, threshold)


# ------------------------------------------------------------------ terminations (each (N,) bool)
def bad_world(env) -> torch.Tensor:
    """The simulator flagged the world, or its action was non-finite."""
    return env.failed


# ------------------------------------------------------------------ observations
def proprio(env) -> torch.Tensor:
    """s^prop (N, 9 + 3J): gravity, base velocities in the base frame, joint offsets, velocities, last action."""
    sim = env.sim
    return O.proprio_obs(sim.root_quat, sim.root_lin_vel_w, sim.root_ang_vel_w, sim.joint_pos, sim.joint_vel,
                         env.default_joint_pos, env.last_actions)  # fmt: skip


def skill_context(env) -> torch.Tensor:
    """(N, C + M): the prior's context tokens and δ of each env (``command.context.packed()``,
    ``chip.context.packing``)."""
    return env.command.context.packed()


def skill_observations(history: int) -> dict[str, dict[str, TermConfig]]:
    """The groups a skill-token policy (and Stage II's prior) reads: ``proprio_history``, the last ``history``
    s^prop frames (the core's ``history_length`` of the ``proprio`` term), and ``context``, the packed context."""
    return {"proprio_history": {"proprio": TermConfig(proprio, history_length=int(history))},
            "context": {"skill_context": TermConfig(skill_context)}}
