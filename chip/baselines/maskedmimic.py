"""MaskedMimic-style generalist (Tessler et al. 2024): a conditional VAE policy distilled from the Stage-I experts,
conditioned on a randomly masked set of future constraints; zero-shot on the tasks.

    state        s^prop, and the object's BPS / proximity where the sample has an object (always visible)
    constraints  F future root positions, F future key-body positions (the 14 tracking bodies), the object
                 target (CHIP's ``object_goal`` token), the heightmap, the text — masked (``chip.baselines.masks``)
    encoder      q(z | s^prop, all future root/body targets, object target)          MLP → (μ_q, log σ²_q)
    prior        p(z | state, visible constraints)        transformer over tokens → (μ_p, log σ²_p)
    decoder      a = D(s^prop, z)                                                     MLP → 29 PD-target actions
    L            ‖D(s^prop, z_q) − a_teacher‖² + β KL(q ‖ p),   z_q ~ q (reparameterised)

Targets are in the current heading frame relative to the root. The context encodings are CHIP's
(``chip.context``: heightmap, BPS, proximity, goal, text tokens), so the same env observation groups feed both.
On a task (``TaskConstraintPolicy``) the goal becomes one sparse constraint: a navigation target the root
position at the last future time (clipped to ``max_speed`` × that time), a relocation target the object target;
the heightmap stays visible; z = μ_p. Shapes: N samples, F future times, B = 14 bodies, L latent size.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from rsl_rl.modules import EmpiricalNormalization
from torch import nn

from chip.algorithms.distillation import DaggerSchedule
from chip.baselines.masks import MaskPattern, default_patterns
from chip.context import ContextSchema, ContextTokenizer
from chip.context.packing import unpack_context
from chip.robot import g1
from chip.utils.rotations import quat_apply_inv, yaw_quat

NUM_BODIES = len(g1.TRACKING_BODIES)
CONSTRAINT_MODALITIES = ("object_goal", "height", "text")  # maskable context modalities, in slot order
STATE_MODALITIES = ("bps", "prox")  # always visible where available
MODEL_MODALITIES = STATE_MODALITIES + CONSTRAINT_MODALITIES


@dataclass
class MaskedMimicModelConfig:
    prop_dim: int = 0  # s^prop width, given by the env
    latent_dim: int = 64
    d_model: int = 256
    n_layers: int = 2
    n_heads: int = 4
    d_ff: int = 512
    tokenizer_hidden: int = 256
    encoder_hidden: list[int] = field(default_factory=lambda: [512, 256])
    decoder_hidden: list[int] = field(default_factory=lambda: [512, 512, 256])
    obs_normalization: bool = True


@dataclass
class MaskedMimicConfig(DaggerSchedule):
    """The model, the constraints and the DAgger distillation (Stage II's schedule and optimizer,
    ``DaggerSchedule``)."""

    model: MaskedMimicModelConfig = field(default_factory=MaskedMimicModelConfig)
    future_s: list[float] = field(default_factory=lambda: [0.2, 0.5, 1.0, 2.0])  # future constraint times [s]
    masks: dict[str, MaskPattern] = field(default_factory=default_patterns)
    kl_weight: float = 0.01  # β
    max_speed: float = 1.0  # zero-shot: a navigation target at most this × future_s[-1] away [m/s] (choice)


def env_schema(text: bool) -> ContextSchema:
    """The context group of the envs (tracking and task): CHIP's modalities; ``human_goal`` only for the zero-shot
    navigation target (the model never reads it)."""
    names = ("height", "bps", "prox", "human_goal", "object_goal") + (("text",) if text else ())
    return ContextSchema(names=names)


def model_schema(schema: ContextSchema) -> ContextSchema:
    return ContextSchema(**{**schema.__dict__, "names": tuple(n for n in schema.names if n in MODEL_MODALITIES)})


# ------------------------------------------------------------------------------------------- constraints
def future_targets(
    root_pos: torch.Tensor, root_quat: torch.Tensor, fut_root: torch.Tensor, fut_body: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(root (N, F, 3), bodies (N, F, 3B)) in the heading frame of the current root (N, 3), (N, 4), of world
    future root positions (N, F, 3) and bodies (N, F, B, 3)."""
    n, f, b = fut_body.shape[:3]
    yaw = yaw_quat(root_quat)
    root = quat_apply_inv(yaw[:, None].expand(-1, f, -1), fut_root - root_pos[:, None])
    body = quat_apply_inv(yaw[:, None, None].expand(-1, f, b, -1), fut_body - root_pos[:, None, None])
    return root, body.reshape(n, f, 3 * b)


def tracking_future(env, future_s: list[float]) -> tuple[torch.Tensor, torch.Tensor]:
    """``future_targets`` of a tracking env: its clips' root and tracking bodies ``future_s`` ahead (clamped to the
    clip's end)."""
    frames = [env.lib.query(env.clip_ids, env.times + t) for t in future_s]
    sim = env.sim
    return future_targets(
        sim.root_pos,
        sim.root_quat,
        torch.stack([f.root_pos for f in frames], 1),
        torch.stack([f.body_pos for f in frames], 1),
    )


def constraint_available(avail: torch.Tensor, schema: ContextSchema, num_future: int) -> torch.Tensor:
    """(N, S) the slots a tracking sample has: every future root/body slot; object target, heightmap, text by δ
    (N, M) of ``schema`` (a modality outside the schema: never)."""
    n = avail.shape[0]
    cols = [avail[:, schema.index(m)] if m in schema.names else avail.new_zeros(n) for m in CONSTRAINT_MODALITIES]
    return torch.cat((avail.new_ones(n, 2 * num_future), torch.stack(cols, -1)), -1)


def visible_context(avail: torch.Tensor, schema: ContextSchema, visible: torch.Tensor, num_future: int) -> torch.Tensor:
    """δ (N, M) of the model's context tokens: state modalities as available, constraint modalities also visible."""
    out = avail.clone()
    for i, m in enumerate(CONSTRAINT_MODALITIES):
        if m in schema.names:
            out[:, schema.index(m)] &= visible[:, 2 * num_future + i]
    return out


# ------------------------------------------------------------------------------------------- model
def mlp(d_in: int, hidden: list[int], d_out: int) -> nn.Sequential:
    layers = []
    for h in hidden:
        layers += [nn.Linear(d_in, h), nn.ELU()]
        d_in = h
    return nn.Sequential(*layers, nn.Linear(d_in, d_out))


def gaussian_kl(mu_q, logvar_q, mu_p, logvar_p) -> torch.Tensor:
    """KL(N(μ_q, σ²_q) ‖ N(μ_p, σ²_p)) (N,) summed over the latent."""
    return 0.5 * (logvar_p - logvar_q + (logvar_q.exp() + (mu_q - mu_p).square()) / logvar_p.exp() - 1).sum(-1)


class MaskedMimicModel(nn.Module):
    """Encoder, conditional prior and decoder of the module docstring. ``schema``: the env's context schema
    (``env_schema``); the model tokenizes its ``MODEL_MODALITIES``."""

    def __init__(self, cfg: MaskedMimicModelConfig, schema: ContextSchema, num_future: int) -> None:
        super().__init__()
        if cfg.prop_dim < 1:
            raise ValueError(f"MaskedMimicModelConfig.prop_dim: expected >= 1 (the env's s^prop), got {cfg.prop_dim}")
        self.cfg, self.env_schema, self.num_future = cfg, schema, num_future
        d, f, lat = cfg.d_model, num_future, cfg.latent_dim
        self.prop_norm = EmpiricalNormalization(cfg.prop_dim) if cfg.obs_normalization else nn.Identity()
        self.tokenizer = ContextTokenizer(model_schema(schema), d, cfg.tokenizer_hidden)
        self.prop_in = nn.Linear(cfg.prop_dim, d)
        self.root_in = nn.Linear(3, d)
        self.body_in = nn.Sequential(
            nn.Linear(3 * NUM_BODIES, cfg.tokenizer_hidden), nn.GELU(), nn.Linear(cfg.tokenizer_hidden, d)
        )
        self.time_emb = nn.Parameter(0.02 * torch.randn(2, f, d))  # root, body × future time
        self.readout = nn.Parameter(0.02 * torch.randn(1, 1, d))
        layer = nn.TransformerEncoderLayer(
            d, cfg.n_heads, cfg.d_ff, 0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
        self.prior_head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 2 * lat))
        enc_in = cfg.prop_dim + f * 3 + f * 3 * NUM_BODIES + 10 + 1
        self.encoder = mlp(enc_in, list(cfg.encoder_hidden), 2 * lat)
        self.decoder = mlp(cfg.prop_dim + lat, list(cfg.decoder_hidden), g1.NUM_JOINTS)

    @property
    def model_schema(self) -> ContextSchema:
        return self.tokenizer.schema

    def _model_avail(self, avail: torch.Tensor) -> torch.Tensor:
        return avail[:, [self.env_schema.index(m) for m in self.model_schema.names]]

    def prior(self, prop, ctx, avail, root, body, visible) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ_p, log σ²_p) (N, L) of s^prop (N, P), the context {modality: (N, ...)} with δ (N, M) of the env
        schema, future targets (N, F, 3), (N, F, 3B) and the visible slots (N, S)."""
        n, f = prop.shape[0], self.num_future
        ctx_tok, present = self.tokenizer(ctx, self._model_avail(visible_context(avail, self.env_schema, visible, f)))
        fut = torch.cat((self.root_in(root) + self.time_emb[0], self.body_in(body) + self.time_emb[1]), 1)  # (N, 2F, d)
        x = torch.cat((self.readout.expand(n, -1, -1), self.prop_in(self.prop_norm(prop))[:, None], ctx_tok, fut), 1)
        ignore = torch.cat((present.new_zeros(n, 2), ~present, ~visible[:, : 2 * f]), 1)  # True = not attended
        mu, logvar = self.prior_head(self.transformer(x, src_key_padding_mask=ignore)[:, 0]).chunk(2, -1)
        return mu, logvar.clamp(-10.0, 5.0)

    def encode(self, prop, ctx, avail, root, body) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ_q, log σ²_q) (N, L) of every future target (the object target where δ_object_goal)."""
        has = (
            avail[:, self.env_schema.index("object_goal")].float()[:, None]
            if "object_goal" in self.env_schema.names
            else prop.new_zeros(prop.shape[0], 1)
        )
        goal = ctx["object_goal"] * has if "object_goal" in ctx else prop.new_zeros(prop.shape[0], 10)
        x = torch.cat((self.prop_norm(prop), root.flatten(1), body.flatten(1), goal, has), -1)
        mu, logvar = self.encoder(x).chunk(2, -1)
        return mu, logvar.clamp(-10.0, 5.0)

    def decode(self, prop: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Actions (N, 29)."""
        return self.decoder(torch.cat((self.prop_norm(prop), z), -1))

    def loss(
        self,
        prop,
        ctx,
        avail,
        root,
        body,
        visible,
        teacher_action,
        kl_weight: float,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """L of one mini-batch and its parts (detached); updates the s^prop statistics in training mode."""
        if self.training and self.cfg.obs_normalization:
            self.prop_norm.update(prop)
        mu_q, lv_q = self.encode(prop, ctx, avail, root, body)
        mu_p, lv_p = self.prior(prop, ctx, avail, root, body, visible)
        z = mu_q + (0.5 * lv_q).exp() * torch.randn(mu_q.shape, device=mu_q.device, generator=generator)
        mse = (self.decode(prop, z) - teacher_action).square().mean()
        kl = gaussian_kl(mu_q, lv_q, mu_p, lv_p).mean()
        return mse + kl_weight * kl, {"action_mse": mse.detach(), "kl": kl.detach()}

    @torch.no_grad()
    def track(self, prop, ctx, avail, root, body) -> torch.Tensor:
        """The full-information tracker's actions D(s^prop, μ_q) (N, 29): what acts during DAgger."""
        return self.decode(prop, self.encode(prop, ctx, avail, root, body)[0])


# ------------------------------------------------------------------------------------------- zero-shot on tasks
def task_constraints(
    ctx: dict[str, torch.Tensor],
    avail: torch.Tensor,
    schema: ContextSchema,
    num_future: int,
    horizon_s: float,
    max_speed: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(root (N, F, 3), bodies (N, F, 3B), visible (N, S)) of a task env's context: the human goal (planar target,
    heading frame) as the root position at the last future time, clipped to ``max_speed`` × ``horizon_s``; the
    object goal, heightmap and text where δ says so; no body targets."""
    n, f = avail.shape[0], num_future
    root = avail.new_zeros(n, f, 3, dtype=torch.float32)
    visible = torch.zeros(n, 2 * f + len(CONSTRAINT_MODALITIES), dtype=torch.bool, device=avail.device)
    if "human_goal" in schema.names:
        d = ctx["human_goal"][:, :2]
        reach = max_speed * horizon_s
        root[:, -1, :2] = d * (reach / (d.norm(dim=-1, keepdim=True) + 1e-6)).clamp(max=1.0)
        visible[:, f - 1] = avail[:, schema.index("human_goal")]
    visible[:, 2 * f :] = constraint_available(avail, schema, f)[:, 2 * f :]
    return root, root.new_zeros(n, f, 3 * NUM_BODIES), visible


class TaskConstraintPolicy(nn.Module):
    """``act(obs)`` -> actions (N, 29) on a task env: the goal as a sparse constraint (``task_constraints``),
    z = μ_p of the conditional prior, a = D(s^prop, z). Reads the ``proprio`` and ``context`` groups."""

    def __init__(self, model: MaskedMimicModel, future_s: list[float], max_speed: float) -> None:
        super().__init__()
        self.model, self.future_s, self.max_speed = model.eval(), list(future_s), float(max_speed)

    @torch.no_grad()
    def act(self, obs, generator: torch.Generator | None = None) -> torch.Tensor:
        m = self.model
        ctx, avail = unpack_context(obs["context"], m.env_schema)
        root, body, visible = task_constraints(
            ctx, avail, m.env_schema, m.num_future, self.future_s[-1], self.max_speed
        )
        prop = obs["proprio"]
        return m.decode(prop, m.prior(prop, ctx, avail, root, body, visible)[0])

    def reset(self, dones: torch.Tensor | None = None) -> None:
        """No recurrent state."""
