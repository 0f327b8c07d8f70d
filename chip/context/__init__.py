"""Stage II/III context features (BPS, proximity, goal tensor), the context schema and per-modality tokenizers.

Pure torch: nothing here imports chip.sim or chip.envs; the env computes features with these functions.
"""

from chip.context.bps import BPS
from chip.context.goal import human_goal, object_goal
from chip.context.proximity import proximity
from chip.context.schema import MODALITIES, ContextSchema
from chip.context.shapes import ObjectShapes
from chip.context.tokens import ContextTokenizer

__all__ = [
    "BPS",
    "MODALITIES",
    "ContextSchema",
    "ContextTokenizer",
    "ObjectShapes",
    "human_goal",
    "object_goal",
    "proximity",
]
