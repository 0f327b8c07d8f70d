"""Stage-I actor: rsl-rl's ``MLPModel`` with a tanh on the action mean (paper: "MLP [512,256,128], ELU, tanh
output"). The critic is rsl-rl's plain ``MLPModel`` (linear value output).

The one place of the actor's shape: its observation groups (``ACTOR_GROUPS``; the critic's ``CRITIC_GROUPS``),
its network settings (``ActorConfig``, the first fields of Stage I's ``PPOConfig``), the rsl-rl Gaussian
(``gaussian_distribution``) and the rebuild from group sizes (``stage1_actor``: what ``chip.policies.Policy``
loads and what Stage I's runner builds through rsl-rl from the same dicts).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP
from tensordict import TensorDict

ACTOR_GROUPS = ("proprio", "reference", "object")  # observation groups the Stage-I actor reads, in order
CRITIC_GROUPS = ("proprio", "reference", "object", "privileged")  # ... and its critic


@dataclass
class ActorConfig:
    """The Stage-I actor's network (paper supplement table "Key hyperparameters for Stage I")."""

    hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])
    activation: str = "elu"
    # not in the paper: 0.25 at env.action_scale 1 is BeyondMimic's joint-space exploration noise (chip.envs.actions)
    init_noise_std: float = 0.25
    obs_normalization: bool = True  # rsl-rl empirical normalisation of actor and critic inputs


def gaussian_distribution(init_std: float) -> dict:
    """rsl-rl's ``distribution_cfg`` of the actor: a Gaussian with one scalar std per action."""
    return {"class_name": "GaussianDistribution", "init_std": init_std, "std_type": "scalar"}


class TanhMLPModel(MLPModel):
    """``MLPModel`` whose MLP ends in tanh, so the Gaussian mean (the deterministic action) lies in [-1, 1]."""

    def __init__(
        self,
        obs,
        obs_groups,
        obs_set,
        output_dim,
        hidden_dims=(512, 256, 128),
        activation="elu",
        obs_normalization=False,
        distribution_cfg=None,
    ) -> None:
        super().__init__(
            obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg
        )
        out_dim = self.distribution.input_dim if self.distribution is not None else output_dim
        self.mlp = MLP(self._get_latent_dim(), out_dim, hidden_dims, activation, last_activation="tanh")
        if self.distribution is not None:
            self.distribution.init_mlp_weights(self.mlp)


def stage1_actor(sizes: dict[str, int], cfg, num_actions: int) -> TanhMLPModel:
    """The Stage-I actor for observation groups of ``sizes`` and the network of ``cfg`` (an ``ActorConfig``)."""
    dummy = TensorDict({g: torch.zeros(1, sizes[g]) for g in ACTOR_GROUPS}, batch_size=[1])
    return TanhMLPModel(
        dummy,
        {"actor": list(ACTOR_GROUPS)},
        "actor",
        num_actions,
        hidden_dims=list(cfg.hidden_dims),
        activation=cfg.activation,
        obs_normalization=cfg.obs_normalization,
        distribution_cfg=gaussian_distribution(cfg.init_noise_std),
    )
