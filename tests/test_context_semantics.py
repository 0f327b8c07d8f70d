"""The paper's context semantics (issue 19, section 1): two goal modalities, scene availability per category,
text only when trained; a schema with the merged goal token of before the split is refused."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from chip.context import BPS, ContextSchema
from chip.motion.categories import category_index
from chip.policies.skill import MODEL_FIELDS, load_stage2_models
from chip.utils.checkpoint import CheckpointError
from chip.utils.config import ConfigError


def test_schema_has_the_papers_two_goal_modalities_and_refuses_the_merged_goal():
    names = ContextSchema().names
    assert names == ("height", "bps", "prox", "human_goal", "object_goal", "text")
    merged = {"height": [16, 16], "goal": [10], "text": [384], "names": ["height", "goal", "text"]}
    want = (
        r"^field 'context_schema\.names': \['height', 'goal', 'text'\] holds the merged 'goal' modality; "
        r"expected 'human_goal' and 'object_goal' in its place"
    )
    ckpt = {**dict.fromkeys(MODEL_FIELDS, {}), "context_schema": merged}  # a Stage-II checkpoint of that schema
    for load in (ContextSchema.from_dict, lambda d: load_stage2_models(ckpt, "cpu")):
        with pytest.raises(CheckpointError, match=want) as e:
            load(merged)
        assert "\n" not in str(e.value)


def test_text_modality_only_when_the_corpus_holds_embeddings():
    from chip.envs.tracking.context import context_schema

    lib = SimpleNamespace(clip_text_embedding=torch.zeros(3, 384))
    assert "text" not in context_schema(lib).names
    lib.clip_text_embedding[1, 5] = 1.0
    assert context_schema(lib).names == ContextSchema().names


def test_stage3_text_follows_the_prior_and_never_enters_navigation():
    from chip.stages.stage3 import text_enabled

    full, no_text = ContextSchema(), ContextSchema().without("text")
    assert not text_enabled("navigation", None, full, True)
    assert not text_enabled("navigation", True, full, True)  # navigation has no relocation phase
    assert text_enabled("relocation", None, full, True)
    assert not text_enabled("relocation", None, full, False)  # text token never trained: auto = off
    assert not text_enabled("compositional", None, no_text, True)
    assert not text_enabled("relocation", False, full, True)
    with pytest.raises(ConfigError, match="never saw text"):
        text_enabled("relocation", True, full, False)
    with pytest.raises(ConfigError, match="no text modality"):
        text_enabled("compositional", True, no_text, True)


def clip_env(categories: list[str], times: list[float], length: float = 2.0):
    """A stand-in tracking env of len(categories) envs, one clip each; the object (slot 0) moves along +x with
    the clip time t (x = t), the root along +y (y = t), so 'now' and 'clip end' give different targets."""
    n = len(categories)
    t_now = torch.tensor(times)
    has_obj = torch.tensor([c not in ("locomotion", "scene") for c in categories])

    def query(clips, t):
        return SimpleNamespace(t=t, root_pos=torch.stack((torch.zeros(n), t, torch.full((n,), 0.8)), -1))

    def objects_in_slots(frame, clips):
        return (torch.stack((frame.t, torch.zeros(n), torch.full((n,), 0.4)), -1)[:, None],)  # (N, M=1, 3)

    quat = torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1)
    sim = SimpleNamespace(
        body_pos_w=torch.zeros(n, 30, 3) + torch.tensor([0.0, 0.0, 0.8]),
        body_quat_w=quat[:, None].repeat(1, 30, 1),
        object_pos_w=torch.zeros(n, 1, 3),
        object_quat_w=quat[:, None],
    )
    cmd = SimpleNamespace(
        obs_present=lambda: has_obj[:, None], to_obs_slots=lambda x: x, objects_in_slots=objects_in_slots
    )
    lib = SimpleNamespace(
        query=query,
        clip_length_s=torch.full((n,), length),
        clip_category=torch.tensor([category_index(c) for c in categories]),
        clip_text_embedding=torch.zeros(n, 384),
    )
    return SimpleNamespace(
        object_assets=("trashcan",),
        num_objects=1,
        device="cpu",
        num_envs=n,
        sim=sim,
        heightmap=lambda: torch.ones(n, 16, 16),
        command=cmd,
        lib=lib,
        clip_ids=torch.arange(n),
        times=t_now,
    )


def test_stage2_goals_and_scene_availability_per_clip():
    from chip.envs.tracking.context import ClipContext

    schema = ContextSchema().without("text")
    env = clip_env(["locomotion", "scene", "trashcan"], [0.3, 0.5, 0.3])
    context = ClipContext(env, schema, BPS(n_points=512), horizon_s=1.0)
    ctx, avail = context()
    col = {m: schema.index(m) for m in schema.names}
    # the paper's availability mask: only the scene clip has a scene (a flat floor is not a scene)
    assert avail[:, col["height"]].tolist() == [False, True, False]
    assert avail[:, col["human_goal"]].tolist() == [True, True, False]
    assert avail[:, col["object_goal"]].tolist() == [False, False, True]
    assert avail[:, col["bps"]].tolist() == [False, False, True]
    # object goal: the object at the clip's *last* frame (x = clip length 2.0), not at the current time 0.3
    torch.testing.assert_close(context.goal_target[2], torch.tensor([2.0, 0.0, 0.4]))
    torch.testing.assert_close(ctx["object_goal"][2, :3], torch.tensor([2.0, 0.0, 0.4 - 0.8]))
    # human goal: the root horizon_s ahead (y = t + 1), clamped to the clip end
    torch.testing.assert_close(context.goal_target[:2, 1], torch.tensor([1.3, 1.5]))
