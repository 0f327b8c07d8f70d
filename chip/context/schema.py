"""The context schema: which modalities the prior conditions on, in which order, and their input shapes.

A model stores its schema (``ContextSchema.to_dict``) so a checkpoint can refuse context laid out differently.
Order matters: the availability mask δ (B, M) and the prior's type embeddings follow ``names``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

MODALITIES: tuple[str, ...] = ("height", "bps", "prox", "goal", "text")


@dataclass(frozen=True)
class ContextSchema:
    """Per-modality input shapes (batch axis excluded)."""

    height: tuple[int, ...] = (16, 16)  # egocentric 1.6 m heightmap, heading frame, minus base height
    bps: tuple[int, ...] = (512,)  # distances of the basis points to the active object's surface, capped
    prox: tuple[int, ...] = (30, 3)  # per G1 body (chip.robot.g1.BODY_NAMES): unit vector · exp(-5‖d‖)
    goal: tuple[int, ...] = (10,)  # padded goal tensor, layout in chip.context.goal
    text: tuple[int, ...] = (384,)  # L2-normalised all-MiniLM-L6-v2 sentence embedding
    names: tuple[str, ...] = MODALITIES

    def __post_init__(self):
        for n in self.names:
            if n not in MODALITIES:
                raise ValueError(f"ContextSchema: unknown modality {n!r}, expected a subset of {MODALITIES}")

    def shape(self, name: str) -> tuple[int, ...]:
        return tuple(getattr(self, name))

    def dim(self, name: str) -> int:
        """Flattened input size of one modality."""
        return math.prod(self.shape(name))

    def index(self, name: str) -> int:
        """Position of a modality in δ and in the token sequence."""
        return self.names.index(name)

    def to_dict(self) -> dict:
        return {k: list(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> ContextSchema:
        return cls(**{k: tuple(v) for k, v in d.items()})
