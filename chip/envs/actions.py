"""Action → joint PD target map (pure functions; shapes (N, J) with J = 29 joints, constants (J,)).

    q_target = q_default + s · (τ_max / k_p) ⊙ u,    s = ``TrackingEnvConfig.action_scale``

τ_max / k_p is the PD offset at which a motor saturates. The paper's actor ends in tanh, so the action mean lies
in [-1, 1]: with mjlab's / BeyondMimic's s = 0.25 (made for a linear head) the knee target is capped at
q_default ± 0.35 rad while the corpus needs up to 3.4× that (docs/results/stage1.md). s = 1 lets every corpus
pose be commanded; the init std 0.25 then gives BeyondMimic's exploration noise in joint space (its std 1.0 ×
its scale 0.25).
"""

from __future__ import annotations

import torch


def pd_targets(u: torch.Tensor, default: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """q = q_default + scale · u."""
    return default + scale * u


def actions_for_targets(q: torch.Tensor, default: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Inverse of ``pd_targets``: the action whose PD target is ``q``."""
    return (q - default) / scale
