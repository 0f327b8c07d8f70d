"""Context-conditioned interaction prior p_θ(q | s^prop_{t-H:t}, U_t) (paper Sec. 3.4) and the CFG helper.

Sequence: [readout, H proprio frames (+ per-frame embedding), M context tokens (+ type embedding)] → pre-LN
transformer encoder → logits over K skill tokens from the readout position. Absent modalities (δ_m = 0, or
dropped) are key-padding-masked, so they cannot influence any other token. In training mode each available
modality is dropped independently with probability ``p_mask`` (needed for unconditional / single-modality
queries, i.e. CFG in Stage III).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from rsl_rl.modules import EmpiricalNormalization
from torch import nn

from chip.context.schema import ContextSchema
from chip.context.tokens import ContextTokenizer


@dataclass
class PriorConfig:
    """Used directly as the run config's ``prior`` entry: the data-given sizes are filled at build time with
    ``with_dims`` (``prop_dim``, 0 there, from the env; ``n_codes`` from the student's codebook)."""

    prop_dim: int = 0  # s^prop per frame; given by the data
    history: int = 5  # H proprio frames, oldest first, the last one is s_t
    n_codes: int = 1024
    d_model: int = 512
    n_layers: int = 4
    n_heads: int = 8
    d_ff: int = 1536
    dropout: float = 0.0
    p_mask: float = 0.3
    tokenizer_hidden: int = 512
    obs_normalization: bool = True  # running mean/std of s^prop, updated in training mode

    def to_dict(self) -> dict:
        return asdict(self)

    def with_dims(self, prop_dim: int, n_codes: int | None = None) -> PriorConfig:
        """This config with the data-given sizes filled in (``n_codes``: the student's codebook size)."""
        return replace(self, prop_dim=int(prop_dim), n_codes=self.n_codes if n_codes is None else int(n_codes))


def modality_dropout(avail: torch.Tensor, p: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """δ (B, M) with each set entry cleared independently with probability p."""
    keep = torch.rand(avail.shape, device=avail.device, generator=generator) >= p
    return avail & keep


class InteractionPrior(nn.Module):
    def __init__(self, cfg: PriorConfig, schema: ContextSchema | None = None):
        super().__init__()
        if cfg.prop_dim < 1:
            raise ValueError(
                f"PriorConfig.prop_dim: expected >= 1 (given by the data: PriorConfig.with_dims), got {cfg.prop_dim}"
            )
        self.cfg, d = cfg, cfg.d_model
        self.tokenizer = ContextTokenizer(schema, d, cfg.tokenizer_hidden)
        self.prop_norm = EmpiricalNormalization(cfg.prop_dim) if cfg.obs_normalization else nn.Identity()
        self.prop_in = nn.Linear(cfg.prop_dim, d)
        self.frame_emb = nn.Parameter(0.02 * torch.randn(cfg.history, d))  # (H, d)
        self.readout = nn.Parameter(0.02 * torch.randn(1, 1, d))
        layer = nn.TransformerEncoderLayer(
            d, cfg.n_heads, cfg.d_ff, cfg.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, cfg.n_codes))

    @property
    def schema(self) -> ContextSchema:
        return self.tokenizer.schema

    def forward(
        self,
        prop: torch.Tensor,  # (B, H, P)
        ctx: dict[str, torch.Tensor],  # name → (B, *shape)
        avail: torch.Tensor,  # (B, M) bool δ in schema order
        drop: bool | None = None,  # modality dropout; default: in training mode
    ) -> torch.Tensor:
        """Logits (B, K)."""
        if self.training if drop is None else drop:
            avail = modality_dropout(avail, self.cfg.p_mask)
        b = prop.shape[0]
        if self.training and self.cfg.obs_normalization:
            self.prop_norm.update(prop.reshape(-1, prop.shape[-1]))
        frames = self.prop_in(self.prop_norm(prop.reshape(-1, prop.shape[-1])).view_as(prop)) + self.frame_emb
        ctx_tok, present = self.tokenizer(ctx, avail)  # (B, M, d), (B, M)
        x = torch.cat((self.readout.expand(b, -1, -1), frames, ctx_tok), 1)  # (B, 1 + H + M, d)
        ignore = torch.cat((present.new_zeros(b, 1 + frames.shape[1]), ~present), 1)  # True = not attended
        return self.head(self.transformer(x, src_key_padding_mask=ignore)[:, 0])

    def loss(self, prop, ctx, avail, codes) -> torch.Tensor:
        """L_prior: cross-entropy (mean over the batch) to the student's tokens (B,)."""
        return F.cross_entropy(self(prop, ctx, avail), codes)


def cfg_masks(avail: torch.Tensor) -> torch.Tensor:
    """δ rows ((1 + M)·B, M) of the CFG passes for δ ``avail`` (B, M): none set (unconditional), then each
    modality m alone, B rows each."""
    b, m = avail.shape
    only = torch.cat((torch.zeros(1, m, dtype=torch.bool), torch.eye(m, dtype=torch.bool))).to(avail.device)
    return only.unsqueeze(1).expand(-1, b, -1).reshape(-1, m)  # unavailable m: gain 0 in ``cfg_combine``


def cfg_combine(logits: torch.Tensor, avail: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """ℓ_cfg (B, K) of the logits (1 + M, B, K) of the ``cfg_masks`` rows, δ ``avail`` (B, M), w (M,)."""
    uncond = logits[0]
    gain = (w.unsqueeze(-1) * avail.T.to(logits.dtype)).unsqueeze(-1)  # (M, B, 1)
    return uncond + (gain * (logits[1:] - uncond)).sum(0)


@torch.no_grad()
def guided_logits(
    prior: InteractionPrior,
    prop: torch.Tensor,  # (B, H, P)
    ctx: dict[str, torch.Tensor],
    avail: torch.Tensor,  # (B, M) bool: the active modalities A(U_t)
    weights: dict[str, float] | float,  # w_m per modality name (missing: 0), or one w for all
) -> torch.Tensor:
    """ℓ_cfg = ℓ_uncond + Σ_{m ∈ A} w_m (ℓ_m − ℓ_uncond), ℓ_m with only modality m kept (B, K).

    One forward pass over (1 + M)·B rows, without modality dropout.
    """
    names = prior.schema.names
    b, m = avail.shape
    w = torch.tensor(
        [weights.get(n, 0.0) if isinstance(weights, dict) else weights for n in names],
        dtype=prop.dtype,
        device=prop.device,
    )  # (M,)
    rep = lambda t: t.repeat(1 + m, *([1] * (t.dim() - 1)))  # noqa: E731
    logits = prior(rep(prop), {k: rep(v) for k, v in ctx.items()}, cfg_masks(avail), drop=False).view(1 + m, b, -1)
    return cfg_combine(logits, avail, w)
