"""Stage-I kinematic early termination and time-outs (pure functions of tensors).

Thresholds (defaults in ``TerminationConfig``, documented in docs/results/stage1.md):
    anchor height    |p_a*^z − p_a^z| > 0.25 m                       (fell / jumped off the reference)
    body position    max_b ||p̃_b* − p_b|| > 0.5 m after the reference alignment (pose diverged; the planar
                     drift is removed by the alignment and handled by the anchor reward, not by termination)
    object position  max over the clip's objects of e_o^p > 0.5 m    (object lost, or the robot drifted away from
                     where the clip meets it). ``object_position_when="present"`` (default) checks every object
                     the clip has, also before it is picked up (m_o = 0): measured on an H200, with the check
                     only where m_o = 1 the robot drifted 0.2-0.7 m from the box during the approach and 34 of
                     40 box clips ended at the moment of the pick-up; "active" is that older behaviour.
    bad world        the simulator flagged the world (NaN / overflow) in the last step
Time-outs (bootstrapped, rsl-rl ``time_outs``) are the env core's (``chip.envs.core.time_outs``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class TerminationConfig:
    """Kinematic early-termination thresholds; ``<= 0`` disables a check."""

    anchor_height: float = 0.25  # m
    body_position: float = 0.5  # m
    object_position: float = 0.5  # m
    object_position_when: str = "present"  # "present": whenever the clip has the object; "active": only m_o = 1


def anchor_height_exceeded(ref_anchor_z: torch.Tensor, anchor_z: torch.Tensor, threshold: float) -> torch.Tensor:
    """|p_a*^z − p_a^z| > threshold (N,) bool."""
    return (ref_anchor_z - anchor_z).abs() > threshold


def body_position_exceeded(body_pos_err: torch.Tensor, threshold: float) -> torch.Tensor:
    """max_b e_b^p > threshold for aligned body position errors (N, B) → (N,) bool."""
    return body_pos_err.amax(dim=-1) > threshold


def object_position_exceeded(obj_pos_err: torch.Tensor, obj_mask: torch.Tensor, threshold: float) -> torch.Tensor:
    """Any active object (mask (N, M)) with relative position error (N, M) > threshold → (N,) bool."""
    return ((obj_pos_err > threshold) & obj_mask).any(dim=-1)
