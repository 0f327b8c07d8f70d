"""Terms every G1 env shares (Stage I tracking, Stage III tasks): they read the env core and the simulator only,
never the command. Plain functions and tables; ``chip.envs.terms.register_builtin_terms`` registers them.

Shapes: N envs, J = 29 joints, L = 30 robot bodies, C contact categories.
"""

from __future__ import annotations

import torch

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


REWARDS = {"action_rate": action_rate, "joint_limit": joint_limit, "undesired_contacts": undesired_contacts}
TERMINATIONS = {"bad_world": bad_world}
OBSERVATIONS = {"proprio": (proprio, lambda env: 9 + 3 * J)}  # name: (func, width(env))
