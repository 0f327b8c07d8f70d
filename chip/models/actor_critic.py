"""Stage-I actor: rsl-rl's ``MLPModel`` with a tanh on the action mean (paper: "MLP [512,256,128], ELU, tanh
output"). The critic is rsl-rl's plain ``MLPModel`` (linear value output)."""

from __future__ import annotations

from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP


class TanhMLPModel(MLPModel):
    """``MLPModel`` whose MLP ends in tanh, so the Gaussian mean (the deterministic action) lies in [-1, 1]."""

    def __init__(self, obs, obs_groups, obs_set, output_dim, hidden_dims=(512, 256, 128), activation="elu",
                 obs_normalization=False, distribution_cfg=None) -> None:  # fmt: skip
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg)  # fmt: skip
        out_dim = self.distribution.input_dim if self.distribution is not None else output_dim
        self.mlp = MLP(self._get_latent_dim(), out_dim, hidden_dims, activation, last_activation="tanh")
        if self.distribution is not None:
            self.distribution.init_mlp_weights(self.mlp)
