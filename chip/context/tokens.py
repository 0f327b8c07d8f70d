"""One tokenizer per context modality into a shared embedding (d_model), plus modality-type embeddings.

``ContextTokenizer(ctx, avail)`` returns tokens (B, M, d) in schema order and ``present`` (B, M): a modality is
present when δ_m is set *and* it is in ``ctx``. Absent tokens must be excluded from attention by the caller
(key-padding mask = ~present); their inputs are replaced by zeros only so that NaN placeholders cannot leak
through 0·NaN into activations or gradients.
"""

from __future__ import annotations

import torch
from torch import nn

from chip.context.schema import ContextSchema


class ContextTokenizer(nn.Module):
    """Per modality: flatten → Linear → GELU → Linear → + type embedding."""

    def __init__(self, schema: ContextSchema | None = None, d_model: int = 512, hidden: int = 512):
        super().__init__()
        self.schema = schema = schema or ContextSchema()
        self.proj = nn.ModuleDict(
            {
                n: nn.Sequential(nn.Linear(schema.dim(n), hidden), nn.GELU(), nn.Linear(hidden, d_model))
                for n in schema.names
            }
        )
        self.type_emb = nn.Parameter(0.02 * torch.randn(len(schema.names), d_model))  # (M, d)

    def forward(self, ctx: dict[str, torch.Tensor], avail: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """ctx: name → (B, *shape) (missing names count as absent); avail δ (B, M) bool → tokens, present."""
        b, d = avail.shape[0], self.type_emb.shape[1]
        tokens, present = [], []
        for i, n in enumerate(self.schema.names):
            if n not in ctx:
                tokens.append(self.type_emb.new_zeros(b, d))
                present.append(torch.zeros_like(avail[:, i]))
                continue
            x = ctx[n].reshape(b, -1)
            if x.shape[1] != self.schema.dim(n):
                raise ValueError(f"context {n!r}: got {tuple(ctx[n].shape[1:])}, schema says {self.schema.shape(n)}")
            x = torch.where(avail[:, i : i + 1], x, torch.zeros_like(x))
            tokens.append(self.proj[n](x) + self.type_emb[i])
            present.append(avail[:, i])
        return torch.stack(tokens, 1), torch.stack(present, 1)  # (B, M, d), (B, M)

    def get_extra_state(self) -> dict:
        return {"schema": self.schema.to_dict()}

    def set_extra_state(self, state: dict) -> None:
        if ContextSchema.from_dict(state["schema"]) != self.schema:
            raise ValueError(f"context schema mismatch: checkpoint {state['schema']}, model {self.schema.to_dict()}")
