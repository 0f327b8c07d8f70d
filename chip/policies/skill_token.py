"""``SkillTokenPolicy``: a token head composed with the frozen VQ decoder D_ψ, observations in, actions out.

The token head is the Stage-II prior p_θ ("pretrained prior only") or π_φ, the copy of it that Stage III
post-trains. One call of ``act(obs)``:

    s^prop history (N, H, P) ← obs["proprio_history"] (N, H·P), oldest frame first
    context {modality: (N, ...)}, δ (N, M) ← obs["context"] (N, C + M)   (``unpack_context``)
    logits (N, K) = head(history, context, δ)        (CFG logits of the head when ``guidance_weight`` > 0)
    (δ_m forced to 0 for the ``masked`` modalities: those the Stage-II prior never trained)
    token (N,) ~ softmax(logits / temperature)         (argmax when ``temperature`` <= 0)
    action u (N, 29) = D_ψ(s^prop_t, e_token)          (the current frame; the env maps u to PD targets)

Both observation groups are provided by the Stage-III task env (``chip.envs.tasks``). This one object is what
Stage III trains (``head``), what its eval loads (``from_checkpoint``) and what an exporter exports.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from chip.context import BPS, ContextSchema
from chip.context.packing import unpack_context
from chip.models.prior import InteractionPrior, PriorConfig, guided_logits
from chip.models.student import VQStudent
from chip.policies.skill import (
    decode_current,
    load_stage2_models,
    sample_tokens,
    untrained_modalities,
)
from chip.utils.checkpoint import CheckpointError, load_checkpoint, written_kind
from chip.utils.kinds import STAGE2_KIND, STAGE3_KIND

HISTORY_GROUP, CONTEXT_GROUP = "proprio_history", "context"  # the observation groups the policy reads


def token_head_inputs(
    obs, schema: ContextSchema, history: int
) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
    """(s^prop history (N, H, P), context {modality: (N, ...)}, δ (N, M) bool) of the observation groups
    ``proprio_history`` (N, H·P) and ``context`` (N, C + M): what a token head reads (also Stage II's prior)."""
    flat = obs[HISTORY_GROUP]
    return (flat.view(flat.shape[0], history, -1), *unpack_context(obs[CONTEXT_GROUP], schema))


class SkillTokenPolicy(nn.Module):
    """``act(obs) -> actions (N, 29)`` through ``head`` (trainable) and the frozen ``student`` decoder + codebook."""

    obs_groups = (HISTORY_GROUP, CONTEXT_GROUP)

    def __init__(
        self,
        head: InteractionPrior,
        student: VQStudent,
        schema: ContextSchema,
        bps: BPS | None = None,
        temperature: float = 0.05,
        guidance_weight: float = 0.0,
        masked: tuple[str, ...] = (),
    ) -> None:
        super().__init__()
        self.head = head.eval()  # eval: its s^prop normaliser frozen, modality dropout off (also while training)
        self.student = student.eval().requires_grad_(False)
        self.schema, self.bps = schema, bps
        self.temperature, self.guidance_weight = float(temperature), float(guidance_weight)
        unknown = [m for m in masked if m not in schema.names]
        if unknown:
            raise ValueError(f"masked modalities {unknown} are not in the schema {list(schema.names)}")
        self.masked = tuple(masked)
        self._keep = torch.tensor([m not in masked for m in schema.names])  # (M,) on the device of the first call

    @property
    def history(self) -> int:
        return self.head.cfg.history

    @property
    def prop_dim(self) -> int:
        return self.head.cfg.prop_dim

    # ---------------------------------------------------------------- building blocks
    def inputs(self, obs) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        """(history (N, H, P), context {modality: (N, ...)}, δ (N, M) bool) of the observation groups; a
        ``masked`` modality has δ = 0 and a zero input (what every caller, PPO and its CFG reference too, reads)."""
        flat = obs[HISTORY_GROUP]  # (N, H·P)
        if flat.shape[-1] != self.history * self.prop_dim:
            raise ValueError(
                f"obs[{HISTORY_GROUP!r}] has width {flat.shape[-1]}; the token head reads "
                f"{self.history} frames of {self.prop_dim}"
            )
        hist, ctx, avail = token_head_inputs(obs, self.schema, self.history)
        if not self.masked:
            return hist, ctx, avail
        if self._keep.device != avail.device:
            self._keep = self._keep.to(avail.device)
        ctx = {k: torch.zeros_like(v) if k in self.masked else v for k, v in ctx.items()}
        return hist, ctx, avail & self._keep

    def logits(self, hist: torch.Tensor, ctx: dict[str, torch.Tensor], avail: torch.Tensor) -> torch.Tensor:
        """(N, K) token logits; classifier-free guided (``guided_logits``) when ``guidance_weight`` > 0."""
        if self.guidance_weight > 0:
            return guided_logits(self.head, hist, ctx, avail, self.guidance_weight)
        return self.head(hist, ctx, avail, drop=False)

    def decode(self, hist: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """Actions (N, 29) of tokens (N,): D_ψ of the current (newest) frame of ``hist`` (N, H, P)."""
        return decode_current(self.student, hist, tokens)

    # ---------------------------------------------------------------- acting
    @torch.no_grad()
    def act(self, obs, generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions (N, 29) of the observation groups ``obs`` (a ``TensorDict`` or a dict of tensors)."""
        hist, ctx, avail = self.inputs(obs)
        return self.decode(hist, sample_tokens(self.logits(hist, ctx, avail), self.temperature, generator))

    def reset(self, dones: torch.Tensor | None = None) -> None:
        """No recurrent state: the history is an observation group of the env."""

    # ---------------------------------------------------------------- loading
    @classmethod
    def from_state(cls, ckpt: dict, device: str = "cpu", source: str = "checkpoint", **kwargs) -> SkillTokenPolicy:
        """The policy of a loaded checkpoint dict: a Stage-III one (head = π_φ) or a Stage-II one (head = p_θ),
        the modalities Stage II never trained masked (``untrained_modalities``; ``source`` names it in errors)."""
        student, prior, bps, schema = load_stage2_models(ckpt, device)
        head = prior
        if ckpt.get("kind") == STAGE3_KIND:
            head = load_token_head(ckpt, "policy_state_dict").to(device).eval()
        return cls(head, student, schema, bps, masked=untrained_modalities(ckpt, schema, source), **kwargs)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu", **kwargs) -> SkillTokenPolicy:
        """Load a ``chip.stage3`` (post-trained π_φ) or ``chip.stage2`` (the prior) checkpoint; ``kwargs``:
        ``temperature``, ``guidance_weight``."""
        kind = written_kind(path) if Path(path).is_file() else STAGE3_KIND  # a missing file: load_checkpoint says so
        if kind not in (STAGE2_KIND, STAGE3_KIND):
            raise CheckpointError(
                f"checkpoint {path} is of kind {kind!r}; a skill-token policy loads {STAGE3_KIND!r} or {STAGE2_KIND!r}"
            )
        return cls.from_state(load_checkpoint(path, kind, map_location=device), device, str(path), **kwargs)


def load_token_head(ckpt: dict, key: str) -> InteractionPrior:
    """The prior architecture of ``ckpt`` (``prior_config``, ``context_schema``) with the weights ``ckpt[key]``."""
    schema = ContextSchema.from_dict(ckpt["context_schema"])
    head = InteractionPrior(PriorConfig(**ckpt["prior_config"]), schema)
    try:
        head.load_state_dict(ckpt[key])
    except RuntimeError as e:
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]  # torch: a header, then one per key
        raise CheckpointError(
            f"'{key}' does not fit the prior its config describes ({lines[1 if len(lines) > 1 else 0]}"
            f"{f' and {len(lines) - 2} more' if len(lines) > 2 else ''})"
        ) from e
    return head
