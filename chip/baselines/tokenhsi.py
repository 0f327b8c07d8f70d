"""TokenHSI-style task policy (Pan et al. 2025): one transformer over tokens — proprioception, the task goal, the
context modalities — with Gaussian actions over the 29 PD targets, trained by PPO on the task env (no VQ prior).

The token transformer is the prior's (``chip.models.prior.InteractionPrior``: readout token, H s^prop frames,
one token per context modality of ``chip.context`` with key-padding of absent ones) with its output head sized
to the 29 action means instead of the K skill logits; the same context encodings as CHIP (heightmap, BPS,
proximity, goal tokens), so the baseline sees what CHIP sees.

    mean (N, 29) = tanh(transformer(s^prop history, context, δ))      std (29,) = exp(log_std), learned
    action ~ N(mean, std²)                                            (eval: the mean)

``TokenPPO`` is Stage III's PPO (``chip.algorithms.post_training.PostTraining``: storage, GAE, clipped surrogate,
clipped value loss, the critic ``TaskCritic``) with a Gaussian policy and no KL to a prior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from chip.algorithms.post_training import PostTraining, PostTrainingConfig, Rollout, TaskCritic
from chip.context import ContextSchema
from chip.models.prior import InteractionPrior, PriorConfig
from chip.policies.skill_token import token_head_inputs
from chip.robot import g1


@dataclass
class TokenPolicyConfig:
    """The transformer's sizes (choice: smaller than the prior's 4 × 512, TokenHSI's scale) and the noise."""

    history: int = 2  # s^prop frames (the current one last)
    d_model: int = 256
    n_layers: int = 3
    n_heads: int = 4
    d_ff: int = 512
    tokenizer_hidden: int = 256
    init_noise_std: float = 0.25  # Stage I's (chip.algorithms.ppo.PPOConfig)


class TokenPolicy(nn.Module):
    """``act(obs)`` -> actions (N, 29) of the task env's ``proprio_history`` and ``context`` groups."""

    def __init__(self, cfg: TokenPolicyConfig, prop_dim: int, schema: ContextSchema, deterministic: bool = True):
        super().__init__()
        self.cfg, self.deterministic = cfg, deterministic
        prior_cfg = PriorConfig(
            prop_dim=prop_dim,
            history=cfg.history,
            n_codes=g1.NUM_JOINTS,
            d_model=cfg.d_model,
            n_layers=cfg.n_layers,
            n_heads=cfg.n_heads,
            d_ff=cfg.d_ff,
            p_mask=0.0,
            tokenizer_hidden=cfg.tokenizer_hidden,
        )
        self.backbone = InteractionPrior(prior_cfg, schema)
        self.log_std = nn.Parameter(torch.full((g1.NUM_JOINTS,), math.log(cfg.init_noise_std)))

    @property
    def schema(self) -> ContextSchema:
        return self.backbone.schema

    @property
    def history(self) -> int:
        return self.cfg.history

    def inputs(self, obs) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        """(s^prop history (N, H, P), context {modality: (N, ...)}, δ (N, M))."""
        return token_head_inputs(obs, self.schema, self.history)

    def mean(self, hist: torch.Tensor, ctx: dict[str, torch.Tensor], avail: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.backbone(hist, ctx, avail, drop=False))  # (N, 29)

    def distribution(self, hist, ctx, avail) -> torch.distributions.Normal:
        mean = self.mean(hist, ctx, avail)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    @torch.no_grad()
    def update_normalization(self, hist: torch.Tensor) -> None:
        """The running s^prop statistics (the backbone's normaliser), from rollout frames (N, H, P)."""
        norm = self.backbone.prop_norm
        if isinstance(norm, nn.Identity):
            return
        norm.train()
        norm.update(hist[:, -1])
        norm.eval()

    @torch.no_grad()
    def act(self, obs, generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions (N, 29): the mean (``deterministic``, the evaluator's default) or a sample."""
        hist, ctx, avail = self.inputs(obs)
        mean = self.mean(hist, ctx, avail)
        if self.deterministic:
            return mean
        noise = torch.randn(mean.shape, device=mean.device, generator=generator)
        return mean + self.log_std.exp() * noise

    def reset(self, dones: torch.Tensor | None = None) -> None:
        """No recurrent state: the history is an observation group of the env."""


class TokenPPO(PostTraining):
    """PPO of a ``TokenPolicy`` with a ``TaskCritic``: Stage III's storage, GAE and update loop unchanged, with a
    Gaussian ``loss`` and no reference prior (``kl_coef`` must be 0). The storage's ``tokens`` (T, N) long hold
    each sample's row t·N + n of ``actions`` (T·N, 29), the sampled actions, so the loop's mini-batch indexing
    carries over as it is."""

    def __init__(self, policy: TokenPolicy, critic: TaskCritic, cfg: PostTrainingConfig) -> None:
        if cfg.kl_coef != 0:
            raise ValueError(f"TokenPPO has no prior to regularise toward: ppo.kl_coef must be 0, got {cfg.kl_coef}")
        self.cfg, self.prior, self.skill_policy, self.token_head = cfg, None, None, None
        self.policy = policy.eval()  # eval: the normaliser moves only in update_normalization
        self.attach(self.policy, critic)
        self.actions: torch.Tensor | None = None  # (T·N, 29)

    @torch.no_grad()
    def act(self, obs, generator: torch.Generator | None = None) -> torch.Tensor:
        """Sampled actions (N, 29); keeps the step's inputs, log-prob and value for ``process_env_step``."""
        hist, ctx, avail = self.policy.inputs(obs)
        self.policy.update_normalization(hist)
        critic_obs = {g: obs[g] for g in self.critic.groups}
        dist = self.policy.distribution(hist, ctx, avail)
        noise = torch.randn(dist.mean.shape, device=dist.mean.device, generator=generator)
        actions = dist.mean + dist.stddev * noise  # (N, 29)
        t_max, n = self.cfg.num_steps_per_env, hist.shape[0]
        if self.storage is None:
            self.storage = Rollout.empty(t_max, n, hist, ctx, avail, critic_obs, 1, False)
            self.actions = torch.zeros(t_max * n, actions.shape[-1], device=actions.device)
        t = self.storage.step
        if t < t_max:  # a full storage: process_env_step says so
            self.actions[t * n : (t + 1) * n] = actions
        rows = t * n + torch.arange(n, device=actions.device)
        self._step = dict(
            hist=hist,
            ctx=ctx,
            avail=avail,
            critic_obs=critic_obs,
            tokens=rows,
            ref=None,
            log_prob=dist.log_prob(actions).sum(-1),
            values=self.critic(critic_obs)[:, 0],
        )
        return actions

    def loss(
        self, hist, ctx, avail, critic_obs, rows, old_log_prob, old_values, returns, advantages, ref_log_prob
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The clipped PPO loss of one mini-batch (Gaussian log-probs summed over the 29 joints)."""
        dist = self.policy.distribution(hist, ctx, avail)
        logp = dist.log_prob(self.actions[rows]).sum(-1)  # (B,) of the sampled actions (B, 29)
        loss, parts = self.ppo_loss(
            logp, old_log_prob, advantages, critic_obs, old_values, returns, dist.entropy().sum(-1).mean()
        )
        parts["action_std"] = self.policy.log_std.exp().mean().detach()
        return loss, parts
