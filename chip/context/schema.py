"""The context schema: which modalities the prior conditions on, in which order, and their input shapes.

A model stores its schema (``ContextSchema.to_dict``) so a checkpoint can refuse context laid out differently.
Order matters: the availability mask δ (B, M) and the prior's type embeddings follow ``names``.

The paper's modalities: context M_C = {height, bps, prox}, goals M_G = {human goal, object goal} (one token and
one CFG term each), and optional text. A stored schema with the merged ``goal`` modality of before the goal
split is refused (``check_schema_dict``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

MODALITIES: tuple[str, ...] = ("height", "bps", "prox", "human_goal", "object_goal", "text")


@dataclass(frozen=True)
class ContextSchema:
    """Per-modality input shapes (batch axis excluded)."""

    height: tuple[int, ...] = (16, 16)  # egocentric 1.6 m heightmap, heading frame, minus base height
    bps: tuple[int, ...] = (512,)  # distances of the basis points to the active object's surface, capped
    prox: tuple[int, ...] = (30, 3)  # per G1 body (chip.robot.g1.BODY_NAMES): unit vector · exp(-5‖d‖)
    human_goal: tuple[int, ...] = (10,)  # padded goal tensor: planar target (chip.context.goal.human_goal)
    object_goal: tuple[int, ...] = (10,)  # padded goal tensor: 3-D object target (chip.context.goal.object_goal)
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
        """The schema a checkpoint stored; ``CheckpointError`` (one line naming the field and the expected
        values) for one that is not a dict of known keys, distinct known ``names`` and positive-integer shapes."""
        check_schema_dict(d)
        return cls(**{k: tuple(v) for k, v in d.items()})

    def without(self, name: str) -> ContextSchema:
        """This schema with modality ``name`` left out (a modality no training data holds)."""
        return ContextSchema(**{**asdict(self), "names": tuple(n for n in self.names if n != name)})


def check_schema_dict(d) -> None:
    """``CheckpointError`` unless ``d`` is a stored schema (``ContextSchema.to_dict``)."""
    from chip.utils.checkpoint import CheckpointError

    keys = [f.name for f in fields(ContextSchema)]
    if not isinstance(d, dict):
        raise CheckpointError(f"field 'context_schema': expected a dict of the keys {keys}, got {type(d).__name__}")
    names = d.get("names", MODALITIES)
    if isinstance(names, (list, tuple)) and "goal" in names:  # the merged goal of before the goal split
        raise CheckpointError(
            f"field 'context_schema.names': {list(names)} holds the merged 'goal' modality; expected "
            f"'human_goal' and 'object_goal' in its place (names among {list(MODALITIES)}): distil it again "
            "with train.py stage=2"
        )
    unknown = sorted(str(k) for k in d if k not in keys)
    if unknown:
        raise CheckpointError(f"field 'context_schema': unknown keys {unknown}, expected keys among {keys}")
    if (
        not isinstance(names, (list, tuple))
        or len(set(map(str, names))) != len(names)
        or any(n not in MODALITIES for n in names)
    ):
        raise CheckpointError(
            f"field 'context_schema.names': expected distinct names among {list(MODALITIES)}, got {names!r}"
        )
    for k, shape in d.items():
        if k != "names" and (
            not isinstance(shape, (list, tuple))
            or not shape
            or any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in shape)
        ):
            raise CheckpointError(f"field 'context_schema.{k}': expected a shape of positive integers, got {shape!r}")
