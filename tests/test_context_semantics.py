"""The paper's context semantics (issue 19, section 1): two goal modalities, scene availability per category,
text only when trained, and the exact upgrade of priors written with the merged goal token."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from torch import nn

from chip.context import BPS, ContextSchema
from chip.context.goal import KIND_INDEX
from chip.context.schema import upgrade_schema_dict
from chip.models.prior import InteractionPrior, PriorConfig, upgrade_prior_state
from chip.motion.categories import category_index
from chip.utils.config import ConfigError


def test_schema_has_the_papers_two_goal_modalities():
    names = ContextSchema().names
    assert names == ("height", "bps", "prox", "human_goal", "object_goal", "text")
    legacy = {"height": [16, 16], "goal": [10], "text": [384], "names": ["height", "goal", "text"]}
    assert upgrade_schema_dict(legacy)["names"] == ["height", "human_goal", "object_goal", "text"]
    assert ContextSchema.from_dict(legacy).names == ("height", "human_goal", "object_goal", "text")


def test_legacy_merged_goal_prior_upgrades_exactly():
    """The legacy object token = goal-MLP(x with the kind flag x[9] = 1) + the goal type embedding; after the
    upgrade the object_goal token of x (no flag) must be the same vector, the human_goal token unchanged."""
    torch.manual_seed(0)
    schema = ContextSchema(names=("height", "human_goal", "object_goal"))
    prior = InteractionPrior(PriorConfig(prop_dim=7, history=2, n_codes=8, d_model=16, n_layers=1, n_heads=2,
                                         d_ff=32, tokenizer_hidden=16), schema)  # fmt: skip
    new_state = prior.state_dict()
    # a legacy state: the goal tokenizer = some MLP, type rows [height, goal]
    legacy_mlp = nn.Sequential(nn.Linear(10, 16), nn.GELU(), nn.Linear(16, 16))
    legacy = {k: v for k, v in new_state.items() if "human_goal" not in k and "object_goal" not in k}
    for k, v in legacy_mlp.state_dict().items():
        legacy[f"tokenizer.proj.goal.{k}"] = v.clone()
    type_goal = torch.randn(16)
    legacy["tokenizer.type_emb"] = torch.stack((new_state["tokenizer.type_emb"][0], type_goal))
    legacy_schema = {"height": [16, 16], "goal": [10], "names": ["height", "goal"]}
    legacy["tokenizer._extra_state"] = {"schema": legacy_schema}

    schema_dict, state = upgrade_prior_state(legacy_schema, legacy)
    upgraded = InteractionPrior(prior.cfg, ContextSchema.from_dict(schema_dict))
    upgraded.load_state_dict(state)  # strict: every key fits the split layout
    x = torch.randn(4, 10)
    x[:, 3:] = 0  # the goal tensors' padding
    tok = upgraded.tokenizer
    with torch.no_grad():
        want_obj = legacy_mlp(x + nn.functional.one_hot(torch.tensor(KIND_INDEX), 10)) + type_goal
        want_human = legacy_mlp(x) + type_goal
        got_obj = tok.proj["object_goal"](x) + tok.type_emb[schema_dict["names"].index("object_goal")]
        got_human = tok.proj["human_goal"](x) + tok.type_emb[schema_dict["names"].index("human_goal")]
    torch.testing.assert_close(got_obj, want_obj, atol=1e-5, rtol=0)
    torch.testing.assert_close(got_human, want_human, atol=1e-5, rtol=0)
    assert upgrade_prior_state(schema_dict, state)[1] is state  # the current layout passes through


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
    sim = SimpleNamespace(body_pos_w=torch.zeros(n, 30, 3) + torch.tensor([0.0, 0.0, 0.8]),
                          body_quat_w=quat[:, None].repeat(1, 30, 1), object_pos_w=torch.zeros(n, 1, 3),
                          object_quat_w=quat[:, None])  # fmt: skip
    cmd = SimpleNamespace(obs_present=lambda: has_obj[:, None], to_obs_slots=lambda x: x,
                          objects_in_slots=objects_in_slots)  # fmt: skip
    lib = SimpleNamespace(query=query, clip_length_s=torch.full((n,), length),
                          clip_category=torch.tensor([category_index(c) for c in categories]),
                          clip_text_embedding=torch.zeros(n, 384))  # fmt: skip
    return SimpleNamespace(object_assets=("trashcan",), num_objects=1, device="cpu", num_envs=n, sim=sim,
                           heightmap=lambda: torch.ones(n, 16, 16),
                           command=cmd, lib=lib, clip_ids=torch.arange(n), times=t_now)  # fmt: skip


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
