"""Stage II's prior inputs as observation groups of the tracking env (``chip.envs.tracking.context``): the
``context`` group is the clip context packed, ``proprio_history`` the last H s^prop frames; a checkpoint's
groups must be the env's (``stage2.check_obs_layout``)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from chip.context import BPS
from chip.context.packing import pack_context, unpack_context
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.context import context_schema
from chip.envs.tracking.env import TrackingEnv
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import write_synthetic_corpus
from chip.utils.checkpoint import CheckpointError

H = 3


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    corpus = write_synthetic_corpus(tmp_path_factory.mktemp("inputs") / "corpus", ("locomotion", "trashcan"), 1, 1.0)
    lib = MotionLibrary(corpus, progress=False)
    schema = dataclasses.replace(context_schema(lib), bps=(64,))  # a small basis: fast on 2 cores
    return TrackingEnv(
        TrackingEnvConfig(sim_backend="mujoco"),
        lib,
        num_envs=2,
        device="cpu",
        context=(schema, BPS(n_points=64, seed=0), 1.0),
        history=H,
    )


def test_context_group_is_the_clip_context_and_history_the_last_frames(env):
    from chip.envs.tracking.context import ClipContext

    obs = env.reset_to(torch.arange(2), torch.arange(2), torch.zeros(2))
    frames = [obs["proprio"]] * H  # a new episode: its first frame H times
    torch.testing.assert_close(obs["proprio_history"], torch.cat(frames[-H:], -1))
    schema = env.command.context.schema
    for _ in range(2):
        obs, _, dones, _ = env.step(torch.zeros(2, env.num_actions))
        assert not dones.any()
        frames.append(obs["proprio"])
        torch.testing.assert_close(obs["proprio_history"], torch.cat(frames[-H:], -1))  # oldest first
        # an independent ClipContext on the same state gives the group's tokens and δ
        fresh = ClipContext(env, schema, env.command.context.observer.bps, 1.0)
        ctx, avail = fresh()
        got_ctx, got_avail = unpack_context(obs["context"], schema)
        assert torch.equal(got_avail, avail)
        for name in schema.names:
            torch.testing.assert_close(got_ctx[name], ctx[name].clamp(-100, 100), msg=name)
        torch.testing.assert_close(obs["context"], pack_context(ctx, avail, schema).clamp(-100, 100))
    # the trashcan clip has its object: bps and the object goal present; locomotion: the human goal
    col = {m: schema.index(m) for m in schema.names}
    clip_category = [env.lib.clip_names[int(c)] for c in env.clip_ids]
    has_object = torch.tensor(["trashcan" in c for c in clip_category])
    assert got_avail[:, col["bps"]].tolist() == has_object.tolist()
    assert got_avail[:, col["human_goal"]].tolist() == (~has_object).tolist()


def test_a_context_without_history_or_with_another_bps_size_is_refused(env):
    schema, make = (
        env.command.context.schema,
        lambda **kw: TrackingEnv(TrackingEnvConfig(sim_backend="mujoco"), env.lib, num_envs=1, **kw),
    )
    with pytest.raises(ValueError, match="history >= 1"):
        make(context=(schema, BPS(n_points=64), 1.0), history=0)
    with pytest.raises(ValueError, match=r"bps token is \(64,\) but the BPS basis has 8 points"):
        make(context=(schema, BPS(n_points=8), 1.0), history=2)


def test_checkpoint_layout_other_groups_or_sizes_are_refused(env):
    from chip.stages.stage2 import check_obs_layout

    now = env.obs_schema
    old = {g: v for g, v in now.items() if g not in ("proprio_history", "context")}  # without the prior's groups
    check_obs_layout(now, now, "model_3.pt", "hint")
    for bad in (
        {**now, "proprio": {"size": 95}},
        {**now, "context": {"size": 7}},
        {g: v for g, v in now.items() if g != "context"},
        old,
    ):
        with pytest.raises(CheckpointError, match=r"model_3\.pt: observation groups .* hint"):
            check_obs_layout(bad, now, "model_3.pt", "hint")
