"""Body–object proximity (paper supp., "interaction feature"): per robot body the vector d_b to the nearest of
the object's surface samples, in the heading frame (root yaw only), as a unit vector scaled by exp(−5‖d_b‖):

    I_b = d_b / (‖d_b‖ + ε) · exp(−5 ‖d_b‖)

Bodies are all 30 G1 bodies (chip.robot.g1.BODY_NAMES) without padding (paper: 32 bodies of its humanoid).
"""

from __future__ import annotations

import torch

from chip.context.shapes import nearest
from chip.utils.rotations import quat_apply_inv, yaw_quat


def proximity(
    body_pos: torch.Tensor,  # (B, L, 3) world
    root_quat: torch.Tensor,  # (B, 4)
    samples: torch.Tensor,  # (B, S, 3) world surface samples of the active object (256 in the paper)
    decay: float = 5.0,
    eps: float = 1e-4,
) -> torch.Tensor:
    """Proximity features (B, L, 3); distant objects give ≈ 0."""
    _, idx = nearest(body_pos, samples)  # (B, L)
    d = torch.gather(samples, 1, idx.unsqueeze(-1).expand(-1, -1, 3)) - body_pos  # (B, L, 3) body → surface
    d = quat_apply_inv(yaw_quat(root_quat).unsqueeze(1).expand(d.shape[:-1] + (4,)), d)
    n = d.norm(dim=-1, keepdim=True)
    return d / (n + eps) * torch.exp(-decay * n)
