"""The prior's / task policy's context in a task env, per phase (``ContextObserver`` does the features).

Phase 0 (navigation): height + the planar goal (heading frame, clipped to 4 m); bps, prox and text absent.
Phase 1 (relocation): height + the 3-D object goal (heading frame, unclipped) + bps + prox of the env's object
+ text (one of the four prompts per env, when prompt embeddings are given). The goal is the command's goal tensor
of this refresh (``TaskCommand.goal``, built once by ``next_target``; the critic's ``goal`` group is the same).
"""

from __future__ import annotations

import torch

from chip.context import BPS, ContextSchema, ObjectShapes
from chip.context.observe import ContextObserver
from chip.context.packing import context_width, pack_context

PROMPTS: tuple[str, ...] = (
    "push the object to the target",
    "lift and move the object to the target",
    "pull the object to the target",
    "kick the object to the target",
)


def prompt_embeddings(dim: int = 384) -> torch.Tensor:
    """(4, dim) L2-normalised embeddings of ``PROMPTS`` by the corpus's text encoder (``chip.motion.text``)."""
    from chip.motion.text import TextEncoder

    emb = torch.as_tensor(TextEncoder()(list(PROMPTS)), dtype=torch.float32)
    if emb.shape[1] != dim:
        raise ValueError(f"text encoder gives {emb.shape[1]}-D embeddings, the prior's schema expects {dim}")
    return emb


class TaskContext:
    """``__call__() -> (ctx {modality: (N, ...)}, δ (N, M) bool)`` of ``env`` (a task env) in schema order."""

    def __init__(self, env, schema: ContextSchema, bps: BPS, prompts: torch.Tensor | None = None) -> None:
        from chip.assets.objects import get_object

        cmd = env.command
        shapes = (
            ObjectShapes.from_assets([get_object(o) for o in cmd.objects]).to(env.device) if cmd.uses_objects else None
        )
        self.env, self.schema, self.observer = env, schema, ContextObserver(schema, bps, shapes)
        self.prompts = None if prompts is None else prompts.to(env.device)

    def __call__(self) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        cmd, sim = self.env.command, self.env.sim
        reloc = cmd.relocating  # (N,)
        obj = dict(object_index=None)
        if cmd.uses_objects:
            obj_pos, obj_quat = cmd.object_pose()
            obj = dict(object_index=torch.where(reloc, cmd.object_index, -1), object_pos=obj_pos, object_quat=obj_quat)
        text = None
        if self.prompts is not None:
            text = self.prompts[cmd.prompt] * reloc[:, None]
        ctx, avail = self.observer(
            sim.root_pos, sim.root_quat, sim.body_pos_w, heightmap=self.env.heightmap(), text=text, **obj
        )
        # the goal modalities: the command's goal tensor of this refresh (built once, the critic reads it too), as
        # the human goal in phase 0 and the object goal in phase 1
        for name, on in (("human_goal", ~reloc), ("object_goal", reloc)):
            if name in self.schema.names:
                ctx[name] = cmd.goal * on[:, None]
                avail[:, self.schema.index(name)] = on
        return ctx, avail

    @property
    def width(self) -> int:
        return context_width(self.schema)

    def packed(self) -> torch.Tensor:
        """The context of every env as one (N, C + M) tensor (``pack_context``)."""
        return pack_context(*self(), self.schema)
