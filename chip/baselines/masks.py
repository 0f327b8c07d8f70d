"""MaskedMimic-style constraint masking: which of a sample's future constraints its conditional prior may see.

The constraint slots of one sample (S = 2F + 3, F future times): the future root positions (F), the future key
body positions (F), the object target, the heightmap, the text. A *pattern* keeps some groups of slots and, with
``keep_prob`` < 1, each kept slot independently with that probability (sparse constraints in time); a sample
draws one pattern by the configured ``weight`` (normalised). A slot the sample does not have (no object, no
scene, no text: δ = 0) stays masked whatever the pattern. Pure torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

GROUPS = ("root", "body", "object_goal", "height", "text")


@dataclass
class MaskPattern:
    weight: float = 1.0  # relative frequency
    keep: list[str] = field(default_factory=lambda: list(GROUPS))  # groups of GROUPS it keeps
    keep_prob: float = 1.0  # each kept slot survives independently with this probability


def default_patterns() -> dict[str, MaskPattern]:
    """Choice (docs/baselines.md): full tracking, sparse in time, root only (navigation-like), object only
    (relocation-like), heightmap + text only, unconditional."""
    return {
        "full": MaskPattern(0.2),
        "sparse": MaskPattern(0.3, keep_prob=0.3),
        "root": MaskPattern(0.2, ["root", "height"], 0.5),
        "object": MaskPattern(0.15, ["object_goal", "height"]),
        "scene_text": MaskPattern(0.05, ["height", "text"]),
        "none": MaskPattern(0.1, []),
    }


def slot_groups(num_future: int) -> list[str]:
    """The group of each of the S slots, in slot order."""
    return ["root"] * num_future + ["body"] * num_future + ["object_goal", "height", "text"]


def pattern_table(patterns: dict[str, MaskPattern], num_future: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(probabilities (P,), kept groups per slot (P, S) bool, keep_prob (P,)) of ``patterns``."""
    bad = {n: [g for g in p.keep if g not in GROUPS] for n, p in patterns.items()}
    bad = {n: g for n, g in bad.items() if g}
    if bad:
        raise ValueError(f"mask patterns keep unknown groups {bad}; groups: {list(GROUPS)}")
    if not patterns or any(p.weight < 0 for p in patterns.values()) or sum(p.weight for p in patterns.values()) <= 0:
        raise ValueError("mask patterns need weights >= 0 with a positive sum")
    if any(not 0 <= p.keep_prob <= 1 for p in patterns.values()):
        raise ValueError("mask patterns' keep_prob must lie in [0, 1]")
    groups = slot_groups(num_future)
    w = torch.tensor([p.weight for p in patterns.values()], dtype=torch.float64)
    keep = torch.tensor([[g in p.keep for g in groups] for p in patterns.values()], dtype=torch.bool)
    prob = torch.tensor([p.keep_prob for p in patterns.values()], dtype=torch.float32)
    return (w / w.sum()).float(), keep, prob


def sample_masks(
    n: int,
    probs: torch.Tensor,
    keep: torch.Tensor,
    keep_prob: torch.Tensor,
    available: torch.Tensor,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(pattern id (n,) long, visible slots (n, S) bool) for samples whose slots ``available`` (n, S) bool: a
    pattern per sample by ``probs`` (P,), its groups ``keep`` (P, S), each kept slot thinned by ``keep_prob``."""
    dev = available.device
    ids = torch.multinomial(probs.to(dev), n, replacement=True, generator=generator)
    thin = torch.rand(available.shape, device=dev, generator=generator) < keep_prob.to(dev)[ids][:, None]
    return ids, keep.to(dev)[ids] & thin & available
