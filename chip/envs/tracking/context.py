"""The prior's context in the tracking env, from each env's clip and the sim (``ContextObserver`` does the
features): what Stage II distils the prior on and what its eval and ``scripts/inspect_skills.py`` roll out with.

height: the env's heightmap of this refresh (``Env.heightmap``: floor + furniture in closed form;
``EnvConfig.heightmap_objects`` is False, so objects reach the prior through bps/prox), available only for clips
of a scene category (``Category.scene``: the paper's availability mask; locomotion, box transport and the object
clips have no scene); bps/prox: the clip's own object (observation slot 0) where the clip has one; object clips →
the object goal (that object's position at the clip's last frame), other clips → the human goal (the clip's root
position ``horizon_s`` ahead, clamped to the clip's end); text: the clip's stored embedding.

``TrackingEnv(..., context=(schema, bps, horizon_s), history=H)`` holds one as ``command.context`` and adds the
``proprio_history`` and ``context`` observation groups (``chip.envs.common_terms.skill_observations``).
"""

from __future__ import annotations

import torch

from chip.context import BPS, ContextSchema, ObjectShapes
from chip.context.observe import GOAL_HUMAN, GOAL_NONE, GOAL_OBJECT, ContextObserver
from chip.context.packing import context_width, pack_context
from chip.motion.categories import CATEGORY_TABLE, get_category


def category_modalities(category: str) -> tuple[str, ...]:
    """The modalities ``ClipContext`` gives (δ = 1) clips of ``category``: height in a scene; bps, prox and the
    object goal with an object, else the human goal (text: per clip, from the corpus's embeddings, not listed)."""
    c = get_category(category)
    return (("height",) if c.scene else ()) + (("bps", "prox", "object_goal") if c.object_asset else ("human_goal",))


def context_schema(lib) -> ContextSchema:
    """The paper's modalities; text only when the library's clips hold text embeddings (else no text token exists,
    so none can enter a Stage-III policy or CFG term untrained)."""
    schema = ContextSchema()
    has_text = bool((lib.clip_text_embedding.norm(dim=-1) > 0).any())
    return schema if has_text else schema.without("text")


class ClipContext:
    """``__call__() -> (ctx {modality: (N, ...)}, δ (N, M) bool)`` of ``env`` (a tracking env) in schema order;
    after each call ``goal_kind`` (N,) long and ``goal_target`` (N, 3) world frame hold the goal it used."""

    def __init__(self, env, schema: ContextSchema, bps: BPS, horizon_s: float) -> None:
        from chip.assets.objects import get_object

        shapes = (
            ObjectShapes.from_assets([get_object(a) for a in env.object_assets]).to(env.device)
            if env.num_objects
            else None
        )
        self.env, self.schema, self.horizon_s = env, schema, float(horizon_s)
        self.observer = ContextObserver(schema, bps, shapes)
        self.scene_category = torch.tensor([c.scene for c in CATEGORY_TABLE], device=env.device)  # (categories,)

    def goal(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Each env's goal kind (N,) long and world target (N, 3) (the module docstring)."""
        env, cmd, lib = self.env, self.env.command, self.env.lib
        clips, n = env.clip_ids, env.num_envs
        ahead = lib.query(clips, torch.minimum(env.times + self.horizon_s, lib.clip_length_s[clips]))
        target, kind = ahead.root_pos, torch.full((n,), GOAL_HUMAN, dtype=torch.long, device=env.device)
        if env.num_objects:
            has = cmd.obs_present()[:, 0]  # (N,) the clip has an object in observation slot 0
            end_pos = cmd.objects_in_slots(lib.query(clips, lib.clip_length_s[clips]), clips)[0]  # (N, M, 3)
            target = torch.where(has[:, None], cmd.to_obs_slots(end_pos)[:, 0], target)
            kind = torch.where(has, GOAL_OBJECT, kind)
        return kind, target

    def __call__(self) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        env, cmd, sim, lib = self.env, self.env.command, self.env.sim, self.env.lib
        clips, n = env.clip_ids, env.num_envs
        body_pos = sim.body_pos_w  # (N, 30, 3)
        root_pos, root_quat = body_pos[:, 0], sim.body_quat_w[:, 0]
        kind, target = self.goal()
        obj = dict(object_index=None)
        if env.num_objects:
            has = cmd.obs_present()[:, 0]
            slots = torch.arange(env.num_objects, device=env.device).expand(n, -1)
            index = torch.where(has, cmd.to_obs_slots(slots)[:, 0], -1)
            obj = dict(
                object_index=index,
                object_pos=cmd.to_obs_slots(sim.object_pos_w)[:, 0],
                object_quat=cmd.to_obs_slots(sim.object_quat_w)[:, 0],
            )
        names = self.schema.names
        kind = torch.where(
            ((kind == GOAL_HUMAN) & ("human_goal" in names)) | ((kind == GOAL_OBJECT) & ("object_goal" in names)),
            kind,
            GOAL_NONE,
        )
        self.goal_kind, self.goal_target = (
            kind,
            target,
        )  # (N,), (N, 3) world frame: read by the prior-alone eval
        return self.observer(
            root_pos,
            root_quat,
            body_pos,
            heightmap=env.heightmap(),
            height_valid=self.scene_category[lib.clip_category[clips]],
            goal_kind=kind,
            goal_target=target,
            text=lib.clip_text_embedding[clips],
            **obj,
        )

    @property
    def width(self) -> int:
        return context_width(self.schema)

    def packed(self) -> torch.Tensor:
        """The context of every env as one (N, C + M) tensor (``chip.context.packing.pack_context``)."""
        return pack_context(*self(), self.schema)

    def goal_distance(self) -> torch.Tensor:
        """(N,) distance to the goal of the last call: human goal = pelvis to target in the plane; object goal =
        the clip's object (observation slot 0) to its target in 3-D; NaN without a goal."""
        env = self.env
        dist = (env.sim.body_pos_w[:, 0, :2] - self.goal_target[:, :2]).norm(dim=-1)
        if env.num_objects:
            obj = env.command.to_obs_slots(env.sim.object_pos_w)[:, 0]
            dist = torch.where(self.goal_kind == GOAL_OBJECT, (obj - self.goal_target).norm(dim=-1), dist)
        return torch.where(self.goal_kind == GOAL_NONE, torch.nan, dist)
