"""One call from an env's state to the prior's context inputs and the availability mask δ (pure torch).

Availability (δ_m = 1) per env: ``height`` where a heightmap is given for that env, ``bps``/``prox`` where the
env has an active object, ``human_goal`` / ``object_goal`` where the env's goal is of that kind (at most one per
env), ``text`` where the clip has an embedding (norm > 0).
An unavailable modality's input is zero; the prior never attends to it (``chip.context.tokens``).
"""

from __future__ import annotations

import torch

from chip.context.bps import BPS
from chip.context.goal import human_goal, object_goal
from chip.context.proximity import proximity
from chip.context.schema import ContextSchema
from chip.context.shapes import ObjectShapes

GOAL_NONE, GOAL_HUMAN, GOAL_OBJECT = -1, 0, 1


class ContextObserver:
    """Binds the schema, the BPS basis and the object shapes; ``__call__`` maps state tensors to (ctx, δ)."""

    def __init__(self, schema: ContextSchema, bps: BPS, shapes: ObjectShapes | None) -> None:
        n_points = bps.points.shape[0]
        if "bps" in schema.names and schema.shape("bps") != (n_points,):
            raise ValueError(
                f"the context schema's bps token is {schema.shape('bps')} but the BPS basis has "
                f"{n_points} points; build both with the same n_points"
            )
        self.schema, self.bps, self.shapes = schema, bps, shapes

    def __call__(
        self,
        root_pos: torch.Tensor,  # (N, 3) world
        root_quat: torch.Tensor,  # (N, 4) wxyz
        body_pos: torch.Tensor,  # (N, L, 3) world, all robot bodies
        heightmap: torch.Tensor | None = None,  # (N, 16, 16) scene height minus base height
        height_valid: torch.Tensor | None = None,  # (N,) bool; default: all envs when a heightmap is given
        object_index: torch.Tensor | None = None,  # (N,) long index into ``shapes`` (-1: no active object)
        object_pos: torch.Tensor | None = None,  # (N, 3) world pose of that object
        object_quat: torch.Tensor | None = None,  # (N, 4)
        goal_kind: torch.Tensor | None = None,  # (N,) long GOAL_NONE / GOAL_HUMAN / GOAL_OBJECT
        goal_target: torch.Tensor | None = None,  # (N, 3) world target (planar for human goals)
        text: torch.Tensor | None = None,  # (N, 384) per-clip embedding, zeros where the clip has none
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        n, dev = root_pos.shape[0], root_pos.device
        none = torch.zeros(n, dtype=torch.bool, device=dev)
        ctx, avail = {}, {}
        for name in self.schema.names:
            ctx[name] = torch.zeros(n, *self.schema.shape(name), device=dev)
            avail[name] = none
        if heightmap is not None and "height" in ctx:
            ctx["height"] = heightmap
            avail["height"] = torch.ones_like(none) if height_valid is None else height_valid.bool()
        if object_index is not None and self.shapes is not None:
            has = object_index >= 0
            if "bps" in ctx:
                ctx["bps"] = self.bps.from_shapes(
                    root_pos, root_quat, self.shapes, object_index, object_pos, object_quat
                )
                avail["bps"] = has
            if "prox" in ctx:
                samples = self.shapes.world_samples(object_index.clamp(min=0), object_pos, object_quat)
                ctx["prox"] = proximity(body_pos, root_quat, samples) * has[:, None, None]
                avail["prox"] = has
        if goal_kind is not None:
            if "human_goal" in ctx:
                ctx["human_goal"] = human_goal(root_pos, root_quat, goal_target)
                avail["human_goal"] = goal_kind == GOAL_HUMAN
            if "object_goal" in ctx:
                ctx["object_goal"] = object_goal(root_pos, root_quat, goal_target)
                avail["object_goal"] = goal_kind == GOAL_OBJECT
        if text is not None and "text" in ctx:
            ctx["text"] = text
            avail["text"] = text.norm(dim=-1) > 0
        for name in ctx:  # unavailable inputs are zero (the tokenizer also masks them)
            ctx[name] = ctx[name] * avail[name].view(-1, *([1] * (ctx[name].dim() - 1)))
        return ctx, torch.stack([avail[name] for name in self.schema.names], -1)  # (N, M)
