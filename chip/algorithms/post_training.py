"""Stage III: PPO post-training of a categorical skill-token policy, regularised toward a CFG-guided prior
(paper Sec. 3.5, supp. table "Stage III RL post-training hyperparameters").

    L_post = L_PPO + λ_KL · E_t[ KL(π_φ(·|s, U) ‖ p_cfg(·|s, U)) ],   p_cfg = softmax(ℓ_cfg)
    ℓ_cfg  = ℓ_uncond + Σ_{m ∈ A(U)} w_m (ℓ_m − ℓ_uncond)              (``chip.models.prior.guided_logits``)

The task policy π_φ is a copy of the prior p_θ (same transformer, 1024-way categorical), trained: the token head
of a ``chip.policies.skill_token.SkillTokenPolicy``, whose frozen VQ decoder D_ψ and codebook turn the sampled
token into the action (``act(obs)`` returns it); the prior is the frozen reference. The critic reads the
privileged state, the goal and the heightmap. The KL is exact (a sum over the K tokens) against the reference
log-probabilities stored at rollout time (the frozen prior does not change during an update).

rsl-rl 5.5.1 (the pinned version) has no categorical distribution, so this is a small PPO in rsl-rl's shape:
``act`` → ``process_env_step`` → ``compute_returns`` → ``update``. Pure torch; no env or sim imports.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from rsl_rl.modules import EmpiricalNormalization
from torch import nn

from chip.models.prior import InteractionPrior, guided_logits
from chip.policies.skill import sample_tokens
from chip.policies.skill_token import SkillTokenPolicy


@dataclass
class PostTrainingConfig:
    learning_rate: float = 5.0e-5  # AdamW, constant
    weight_decay: float = 1.0e-6
    gamma: float = 0.99
    lam: float = 0.95
    clip_param: float = 0.2
    num_steps_per_env: int = 32  # rollout horizon
    minibatch_size: int = 8192
    num_learning_epochs: int = 2
    max_grad_norm: float = 1.0
    kl_coef: float = 0.01  # λ_KL; 0 = the "w/o prior regularisation" ablation (no prior passes at all)
    guidance_weight: float = 1.5  # the CFG scale w_m of the KL reference, every active modality
    prior_context: bool = True  # False = the "w/o context prior" ablation: KL to the unconditional prior
    entropy_coef: float = 0.0  # choice: the KL to the prior already keeps π_φ stochastic
    value_loss_coef: float = 1.0  # choice: Stage I's
    use_clipped_value_loss: bool = True


# ------------------------------------------------------------------------------------------- reference prior
def reference_log_probs(
    prior: InteractionPrior,
    hist: torch.Tensor,
    ctx: dict[str, torch.Tensor],
    avail: torch.Tensor,
    guidance_weight: float,
    use_context: bool,
) -> torch.Tensor:
    """log p_cfg (B, K) of the frozen prior; ``use_context=False``: log softmax(ℓ_uncond).

    All 1 + M prior passes run as one batched call (``guided_logits``)."""
    with torch.no_grad():
        if use_context:
            logits = guided_logits(prior, hist, ctx, avail, guidance_weight)
        else:
            logits = prior(hist, ctx, torch.zeros_like(avail), drop=False)
        return F.log_softmax(logits, -1)


def categorical_kl(logp: torch.Tensor, logq: torch.Tensor) -> torch.Tensor:
    """Exact KL(p ‖ q) = Σ_k p_k (log p_k − log q_k) (B,) of log-probabilities (B, K)."""
    return (logp.exp() * (logp - logq)).sum(-1)


# ------------------------------------------------------------------------------------------- critic
@dataclass
class TaskCriticConfig:
    """The critic's sizes (Stage III's ``critic.*``); defaults = the paper's table."""

    d_model: int = 512
    n_layers: int = 2
    n_heads: int = 4
    d_ff: int = 1024
    head: list[int] = field(default_factory=lambda: [512, 256])  # hidden widths of the MLP on the readout token


class TaskCritic(nn.Module):
    """V(s): one token per input group (privileged state, goal, heightmap) + a readout token → 2-layer pre-LN
    transformer (d 512, 4 heads, FFN 1024, GELU) → MLP [512, 256, 1] on the readout. Inputs are normalised by
    running statistics (``update_normalization``). ``dims``: {group: width}, given by the env."""

    def __init__(self, dims: dict[str, int], cfg: TaskCriticConfig | None = None) -> None:
        super().__init__()
        cfg = cfg or TaskCriticConfig()
        d_model, n_layers, n_heads, d_ff, head = cfg.d_model, cfg.n_layers, cfg.n_heads, cfg.d_ff, tuple(cfg.head)
        self.groups = list(dims)
        self.norm = nn.ModuleDict({g: EmpiricalNormalization(n) for g, n in dims.items()})
        self.embed = nn.ModuleDict({g: nn.Linear(n, d_model) for g, n in dims.items()})
        self.type_emb = nn.Parameter(0.02 * torch.randn(len(dims) + 1, d_model))  # readout first
        layer = nn.TransformerEncoderLayer(
            d_model, n_heads, d_ff, 0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)
        layers, d = [nn.LayerNorm(d_model)], d_model
        for h in head:
            layers += [nn.Linear(d, h), nn.ELU()]
            d = h
        self.head = nn.Sequential(*layers, nn.Linear(d, 1))

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Values (B, 1) of critic inputs {group: (B, n_g)}."""
        b = obs[self.groups[0]].shape[0]
        tok = [self.type_emb[0].expand(b, -1)]
        tok += [self.embed[g](self.norm[g](obs[g])) + self.type_emb[i + 1] for i, g in enumerate(self.groups)]
        return self.head(self.transformer(torch.stack(tok, 1))[:, 0])

    @torch.no_grad()
    def update_normalization(self, obs: dict[str, torch.Tensor]) -> None:
        for g in self.groups:
            self.norm[g].train()
            self.norm[g].update(obs[g])
            self.norm[g].eval()


# ------------------------------------------------------------------------------------------- storage
@dataclass
class Rollout:
    """Fixed (T, N, ...) tensors of one rollout; ``ctx`` / ``critic_obs`` are dicts of such tensors."""

    hist: torch.Tensor  # (T, N, H, P)
    ctx: dict[str, torch.Tensor]
    avail: torch.Tensor  # (T, N, M) bool
    critic_obs: dict[str, torch.Tensor]
    tokens: torch.Tensor  # (T, N) long
    log_prob: torch.Tensor  # (T, N) log π_old(token)
    values: torch.Tensor  # (T, N)
    rewards: torch.Tensor  # (T, N)
    dones: torch.Tensor  # (T, N)
    ref_log_prob: torch.Tensor | None  # (T, N, K) log p_cfg; None without the KL term
    returns: torch.Tensor = field(default=None)  # (T, N)
    advantages: torch.Tensor = field(default=None)  # (T, N)
    step: int = 0

    @classmethod
    def empty(cls, t: int, n: int, hist, ctx, avail, critic_obs, n_codes: int, with_ref: bool) -> Rollout:
        """Buffers shaped like one step's inputs (hist (N, H, P), ctx/critic_obs dicts, avail (N, M))."""
        like = lambda x: torch.zeros((t,) + tuple(x.shape), dtype=x.dtype, device=x.device)  # noqa: E731
        z = lambda dt=torch.float32: torch.zeros(t, n, dtype=dt, device=hist.device)  # noqa: E731
        ref = torch.zeros(t, n, n_codes, device=hist.device) if with_ref else None
        return cls(
            like(hist),
            {k: like(v) for k, v in ctx.items()},
            like(avail),
            {k: like(v) for k, v in critic_obs.items()},
            z(torch.long),
            z(),
            z(),
            z(),
            z(),
            ref,
        )

    def flat(self, name: str) -> torch.Tensor | dict[str, torch.Tensor]:
        x = getattr(self, name)
        if isinstance(x, dict):
            return {k: v.flatten(0, 1) for k, v in x.items()}
        return None if x is None else x.flatten(0, 1)


# ------------------------------------------------------------------------------------------- algorithm
class PostTraining:
    """PPO for π_φ with the KL to the frozen CFG prior; ``critic`` a ``TaskCritic``.

    ``policy``: the ``SkillTokenPolicy`` whose token head is π_φ (``act(obs)`` then returns actions), or π_φ
    alone (an ``InteractionPrior``; ``act_tokens`` only), or None: π_φ = a copy of ``prior``. Attributes:
    ``token_head`` (π_φ, the network trained and saved as ``policy_state_dict``) and ``skill_policy`` (the
    ``SkillTokenPolicy`` around it, obs → actions; None without one)."""

    def __init__(
        self,
        prior: InteractionPrior,
        critic: TaskCritic,
        cfg: PostTrainingConfig,
        policy: SkillTokenPolicy | InteractionPrior | None = None,
    ) -> None:
        self.cfg = cfg
        self.prior = prior.eval().requires_grad_(False)  # frozen reference p_θ
        self.skill_policy = policy if isinstance(policy, SkillTokenPolicy) else None
        head = policy.head if self.skill_policy is not None else policy
        # π_φ = a copy of p_θ; eval mode keeps its s^prop normaliser frozen and its modality dropout off
        self.token_head = (copy.deepcopy(prior) if head is None else head).eval().requires_grad_(True)
        self.attach(self.token_head, critic)

    def attach(self, trained: nn.Module, critic: TaskCritic) -> None:
        """The trained networks (``trained``: saved as ``policy_state_dict``; the critic), their AdamW and an
        empty rollout storage."""
        self.trained, self.critic = trained, critic
        params = list(trained.parameters()) + list(critic.parameters())
        c = self.cfg
        self.optimizer = torch.optim.AdamW(params, lr=c.learning_rate, weight_decay=c.weight_decay)
        self.storage: Rollout | None = None
        self._step: dict = {}

    def storage_reset(self) -> None:
        """Start a new rollout (drops the steps of one that was cut off)."""
        if self.storage is not None:
            self.storage.step = 0

    @property
    def with_kl(self) -> bool:
        return self.cfg.kl_coef > 0

    # ---------------------------------------------------------------- rollout
    @torch.no_grad()
    def act(self, obs, generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions (N, 29) of the env's observation groups ``obs``: the skill-token policy's inputs → a token
        sampled from π_φ (stored with its log-prob, value, reference) → the frozen decoder."""
        hist, ctx, avail = self.skill_policy.inputs(obs)
        tokens = self.act_tokens(hist, ctx, avail, {g: obs[g] for g in self.critic.groups}, generator)
        return self.skill_policy.decode(hist, tokens)

    @torch.no_grad()
    def act_tokens(
        self,
        hist: torch.Tensor,
        ctx: dict,
        avail: torch.Tensor,
        critic_obs: dict,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Sample tokens (N,) from π_φ (temperature 1) and keep the step's inputs, log-prob, value and reference."""
        logits = self.token_head(hist, ctx, avail, drop=False)  # (N, K)
        tokens = sample_tokens(logits, 1.0, generator)
        ref = (
            reference_log_probs(self.prior, hist, ctx, avail, self.cfg.guidance_weight, self.cfg.prior_context)
            if self.with_kl
            else None
        )
        if self.storage is None:
            self.storage = Rollout.empty(
                self.cfg.num_steps_per_env, hist.shape[0], hist, ctx, avail, critic_obs, logits.shape[-1], self.with_kl
            )
        self._step = dict(
            hist=hist,
            ctx=ctx,
            avail=avail,
            critic_obs=critic_obs,
            tokens=tokens,
            ref=ref,
            log_prob=F.log_softmax(logits, -1).gather(-1, tokens[:, None])[:, 0],
            values=self.critic(critic_obs)[:, 0],
        )
        return tokens

    @torch.no_grad()
    def process_env_step(self, rewards: torch.Tensor, dones: torch.Tensor, time_outs: torch.Tensor) -> None:
        """Store the step; time-outs are bootstrapped (r += γ V(s)), as rsl-rl does."""
        st, s, t = self.storage, self._step, self.storage.step
        if t >= self.cfg.num_steps_per_env:
            raise RuntimeError("rollout storage is full: call update() every num_steps_per_env steps")
        st.hist[t], st.avail[t], st.tokens[t] = s["hist"], s["avail"], s["tokens"]
        for k, v in s["ctx"].items():
            st.ctx[k][t] = v
        for k, v in s["critic_obs"].items():
            st.critic_obs[k][t] = v
        st.log_prob[t], st.values[t] = s["log_prob"], s["values"]
        st.rewards[t] = rewards + self.cfg.gamma * s["values"] * time_outs.float()
        st.dones[t] = dones.float()
        if st.ref_log_prob is not None:
            st.ref_log_prob[t] = s["ref"]
        st.step = t + 1

    @torch.no_grad()
    def compute_returns(self, last_obs) -> None:
        """GAE(γ, λ) returns and advantages (``last_obs``: the observation after the rollout's last step, the
        critic reads its groups); advantages normalised over the rollout."""
        st, c = self.storage, self.cfg
        next_value = self.critic({g: last_obs[g] for g in self.critic.groups})[:, 0]
        adv = torch.zeros_like(next_value)
        st.returns = torch.zeros_like(st.values)
        for t in reversed(range(st.step)):
            not_done = 1.0 - st.dones[t]
            delta = st.rewards[t] + not_done * c.gamma * next_value - st.values[t]
            adv = delta + not_done * c.gamma * c.lam * adv
            st.returns[t] = adv + st.values[t]
            next_value = st.values[t]
        a = st.returns - st.values
        st.advantages = (a - a.mean()) / (a.std() + 1e-8)

    # ---------------------------------------------------------------- update
    def loss(
        self, hist, ctx, avail, critic_obs, tokens, old_log_prob, old_values, returns, advantages, ref_log_prob
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """L_post of one mini-batch and its parts (detached)."""
        c = self.cfg
        logp_all = F.log_softmax(self.token_head(hist, ctx, avail, drop=False), -1)  # (B, K)
        logp = logp_all.gather(-1, tokens[:, None])[:, 0]
        entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
        kl = categorical_kl(logp_all, ref_log_prob).mean() if ref_log_prob is not None else logp.new_zeros(())
        loss, parts = self.ppo_loss(logp, old_log_prob, advantages, critic_obs, old_values, returns, entropy)
        parts["kl_prior"] = kl.detach()
        return loss + c.kl_coef * kl, parts

    def ppo_loss(
        self, logp, old_log_prob, advantages, critic_obs, old_values, returns, entropy
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The clipped surrogate + the (clipped) value loss − the entropy bonus of one mini-batch
        (``logp``: log π(sample) (B,)) and its parts (detached)."""
        c = self.cfg
        ratio = torch.exp(logp - old_log_prob)
        surrogate = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - c.clip_param, 1 + c.clip_param)).mean()
        values = self.critic(critic_obs)[:, 0]
        if c.use_clipped_value_loss:
            clipped = old_values + (values - old_values).clamp(-c.clip_param, c.clip_param)
            value_loss = torch.max((values - returns).square(), (clipped - returns).square()).mean()
        else:
            value_loss = (values - returns).square().mean()
        loss = surrogate + c.value_loss_coef * value_loss - c.entropy_coef * entropy
        parts = {
            "surrogate": surrogate,
            "value": value_loss,
            "entropy": entropy,
            "ratio_clipped": ((ratio - 1).abs() > c.clip_param).float().mean(),
        }
        return loss, {k: v.detach() for k, v in parts.items()}

    def update(self) -> dict[str, float]:
        """``num_learning_epochs`` passes over shuffled mini-batches of the rollout; mean loss parts."""
        st, c = self.storage, self.cfg
        if st.step != c.num_steps_per_env:
            raise RuntimeError(f"update() after {st.step} of num_steps_per_env={c.num_steps_per_env} steps")
        names = (
            "hist",
            "ctx",
            "avail",
            "critic_obs",
            "tokens",
            "log_prob",
            "values",
            "returns",
            "advantages",
            "ref_log_prob",
        )  # the argument order of ``loss``
        flat = [st.flat(k) for k in names]  # (T·N, ...) each
        n = st.tokens.numel()
        num_mb = max(1, n // c.minibatch_size)
        take = lambda x, i: None if x is None else ({k: v[i] for k, v in x.items()} if isinstance(x, dict) else x[i])  # noqa: E731
        sums: dict[str, float] = {}
        for _ in range(c.num_learning_epochs):
            for idx in torch.randperm(n, device=st.tokens.device).chunk(num_mb):
                loss, parts = self.loss(*(take(x, idx) for x in flat))
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.trained.parameters(), c.max_grad_norm)
                nn.utils.clip_grad_norm_(self.critic.parameters(), c.max_grad_norm)
                self.optimizer.step()
                for k, v in parts.items():
                    sums[k] = sums.get(k, 0.0) + float(v)
        self.critic.update_normalization(st.flat("critic_obs"))
        st.step = 0
        return {k: v / (num_mb * c.num_learning_epochs) for k, v in sums.items()}

    # ---------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict:
        return {
            "policy_state_dict": self.trained.state_dict(),
            "critic_state_dict": self.critic.state_dict(),
            "optimizer_state_dict": self.optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.trained.load_state_dict(state["policy_state_dict"])
        self.critic.load_state_dict(state["critic_state_dict"])
        self.optimizer.load_state_dict(state["optimizer_state_dict"])
