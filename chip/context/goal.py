"""The padded 10-D goal tensor (paper supp.: "shared padded 10-D target tensor"), in the heading frame (root yaw).

Layout: [0:3] displacement root → target, everything else 0 (the paper's layout).
    human  = planar target displacement (x, y, 0), clipped to ``max_dist`` (paper: 4 m, compositional task)
    object = 3-D object-target position relative to the root (not clipped)
The two goals are separate modalities (``human_goal``, ``object_goal``: own token, own CFG term), so no kind
flag is needed.
"""

from __future__ import annotations

import torch

from chip.utils.rotations import quat_apply_inv, yaw_quat

GOAL_DIM = 10


def _in_heading(root_pos: torch.Tensor, root_quat: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return quat_apply_inv(yaw_quat(root_quat), target - root_pos)  # (B, 3)


def human_goal(root_pos: torch.Tensor, root_quat: torch.Tensor, target: torch.Tensor, max_dist: float = 4.0):
    """Goal tensor (B, 10) for a planar target; target (B, 2) or (B, 3) world (its z is ignored)."""
    tgt = torch.cat((target[:, :2], root_pos[:, 2:]), -1)
    d = _in_heading(root_pos, root_quat, tgt)[:, :2]
    d = d * (max_dist / (d.norm(dim=-1, keepdim=True) + 1e-6)).clamp(max=1.0)
    out = root_pos.new_zeros(root_pos.shape[0], GOAL_DIM)
    out[:, :2] = d
    return out


def object_goal(root_pos: torch.Tensor, root_quat: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Goal tensor (B, 10) for a 3-D object target (B, 3) world."""
    out = root_pos.new_zeros(root_pos.shape[0], GOAL_DIM)
    out[:, :3] = _in_heading(root_pos, root_quat, target)
    return out
