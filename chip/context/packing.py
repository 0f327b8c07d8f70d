"""The ``context`` observation group: every modality of a context flattened in schema order, then δ as 0/1.

``pack_context`` is what an env's ``skill_context`` term writes (``chip.envs.common_terms``); ``unpack_context``
is what a skill-token policy reads back (``chip.policies.skill_token``). Shapes: N envs, M modalities, C the sum
of the modalities' flattened widths.
"""

from __future__ import annotations

import torch

from chip.context.schema import ContextSchema


def context_width(schema: ContextSchema) -> int:
    """Width C + M of the packed context."""
    return sum(schema.dim(n) for n in schema.names) + len(schema.names)


def pack_context(ctx: dict[str, torch.Tensor], avail: torch.Tensor, schema: ContextSchema) -> torch.Tensor:
    """(N, C + M) of the context ``ctx`` {modality: (N, ...)} and δ ``avail`` (N, M) bool."""
    n = avail.shape[0]
    return torch.cat([ctx[name].reshape(n, -1) for name in schema.names] + [avail.float()], -1)


def unpack_context(packed: torch.Tensor, schema: ContextSchema) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """({modality: (N, *shape)}, δ (N, M) bool) of a packed context (N, C + M); views, no copy."""
    if packed.shape[-1] != context_width(schema):
        raise ValueError(
            f"packed context has width {packed.shape[-1]}; schema {list(schema.names)} packs to {context_width(schema)}"
        )
    n, ctx, i = packed.shape[0], {}, 0
    for name in schema.names:
        d = schema.dim(name)
        ctx[name] = packed[:, i : i + d].reshape(n, *schema.shape(name))
        i += d
    return ctx, packed[:, i:] > 0.5
