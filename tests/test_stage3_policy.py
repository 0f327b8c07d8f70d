"""``SkillTokenPolicy`` and the two observation groups it reads: the s^prop history group against a per-env list
reference, the packed context round trip, sampling,
guidance, and loading from Stage-II / Stage-III checkpoints."""

from __future__ import annotations

import pytest
import torch

from chip.context import BPS, ContextSchema
from chip.context.packing import context_width, pack_context, unpack_context
from chip.envs.history import FrameHistory
from chip.models.prior import InteractionPrior, PriorConfig, guided_logits
from chip.models.student import StudentConfig, VQStudent
from chip.models.vq import VQConfig
from chip.policies.skill_token import SkillTokenPolicy

SCHEMA = ContextSchema()
N, H, P, K = 4, 3, 5, 6


def tiny(seed: int = 0) -> SkillTokenPolicy:
    torch.manual_seed(seed)
    student = VQStudent(
        StudentConfig(obs_dim=7, prop_dim=P, encoder_hidden=(8,), decoder_hidden=(8,), vq=VQConfig(n_codes=K, dim=3))
    )
    head = InteractionPrior(
        PriorConfig(
            prop_dim=P,
            history=H,
            n_codes=K,
            d_model=16,
            n_layers=1,
            n_heads=2,
            d_ff=32,
            tokenizer_hidden=16,
            obs_normalization=False,
        ),
        SCHEMA,
    )
    return SkillTokenPolicy(head, student, SCHEMA, BPS())


def random_context(seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    ctx = {n: torch.randn(N, *SCHEMA.shape(n), generator=g) for n in SCHEMA.names}
    return ctx, torch.rand(N, len(SCHEMA.names), generator=g) > 0.4


def reference_history(frames_so_far: list[list[torch.Tensor]], frame: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
    """Per env a Python list of its frames: a new episode keeps only its first frame, then the last H are the
    history, padded at the front with the oldest (the episode's first frame). An independent reference."""
    for i in range(N):
        frames_so_far[i] = [frame[i]] if bool(done[i]) or not frames_so_far[i] else frames_so_far[i] + [frame[i]]
    rows = []
    for frames in frames_so_far:
        last = frames[-H:]
        rows.append(torch.stack([last[0]] * (H - len(last)) + last))
    return torch.stack(rows)  # (N, H, P)


def test_history_group_pushes_once_per_step_and_restarts_on_a_new_episode():
    """Frames pushed once per step, a new episode (episode length 0) restarts with its frame H times, a second
    refresh without a step (``reset_and_observe``) pushes nothing."""
    g = torch.Generator().manual_seed(0)
    hist = FrameHistory(H)
    length = torch.zeros(N, dtype=torch.long)
    frame = torch.randn(N, P, generator=g)
    frames: list[list[torch.Tensor]] = [[] for _ in range(N)]
    ref = reference_history(frames, frame, torch.ones(N, dtype=torch.bool))
    torch.testing.assert_close(hist(frame, length).reshape(N, H, P), ref)
    for t in range(7):
        frame = torch.randn(N, P, generator=g)
        done = torch.tensor([t == 2, False, t in (3, 4), t == 6])
        length = torch.where(done, 0, length + 1)  # the env core: +1 per step, 0 after a reset
        ref = reference_history(frames, frame, done)
        torch.testing.assert_close(hist(frame, length).reshape(N, H, P), ref)
    again = hist(frame, length)  # refreshed again without a step: unchanged
    torch.testing.assert_close(again.reshape(N, H, P), ref)


def test_context_group_round_trip_and_width():
    ctx, avail = random_context()
    packed = pack_context(ctx, avail, SCHEMA)
    assert packed.shape == (N, context_width(SCHEMA))
    back, back_avail = unpack_context(packed, SCHEMA)
    assert torch.equal(back_avail, avail) and list(back) == list(SCHEMA.names)
    for n in SCHEMA.names:
        assert torch.equal(back[n], ctx[n]), n
    with pytest.raises(ValueError, match="packs to"):
        unpack_context(packed[:, 1:], SCHEMA)


def test_act_samples_the_heads_tokens_and_guidance_uses_cfg_logits():
    policy = tiny()
    ctx, avail = random_context()
    hist = torch.randn(N, H, P)
    obs = {"proprio_history": hist.flatten(1), "context": pack_context(ctx, avail, SCHEMA)}
    policy.temperature = 0.0
    want = policy.student.decode(hist[:, -1], policy.head(hist, ctx, avail, drop=False).argmax(-1))
    torch.testing.assert_close(policy.act(obs), want)
    policy.guidance_weight = 2.5
    guided = guided_logits(policy.head, hist, ctx, avail, 2.5).argmax(-1)
    torch.testing.assert_close(policy.act(obs), policy.student.decode(hist[:, -1], guided))
    policy.guidance_weight, policy.temperature = 0.0, 1.0  # a sample: reproducible with the generator
    a = policy.act(obs, torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, policy.act(obs, torch.Generator().manual_seed(3)))
    with pytest.raises(ValueError, match="proprio_history"):
        policy.act({**obs, "proprio_history": obs["proprio_history"][:, 1:]})


def test_from_checkpoint_loads_the_prior_of_stage2_and_pi_phi_of_stage3(tmp_path):
    """A Stage-II checkpoint gives head = p_θ; a Stage-III one (written by ``stage3.save``) head = π_φ, with the
    same frozen decoder; another kind is one ``CheckpointError`` line."""
    from chip.algorithms.post_training import PostTraining, PostTrainingConfig, TaskCritic, TaskCriticConfig
    from chip.stages.stage2 import save as save_stage2
    from chip.stages.stage3 import save as save_stage3
    from chip.utils.checkpoint import CheckpointError, load_checkpoint

    policy = tiny()
    p2 = save_stage2(
        tmp_path / "s2.pt",
        policy.student,
        policy.head,
        BPS(),
        SCHEMA,
        {"proprio": {"terms": ["proprio"], "size": P}},
        ["locomotion"],
        {"corpus": "none"},
        0,
        trained_modalities=dict.fromkeys(SCHEMA.names, 1),
        trained_objects={},
    )
    from_s2 = SkillTokenPolicy.from_checkpoint(p2)
    ctx, avail = random_context()
    hist = torch.randn(N, H, P)
    torch.testing.assert_close(from_s2.head(hist, ctx, avail, drop=False), policy.head(hist, ctx, avail, drop=False))
    critic = TaskCritic({"privileged": 2}, TaskCriticConfig(d_model=8, n_layers=1, n_heads=2, d_ff=16, head=[8]))
    alg = PostTraining(
        policy.head, critic, PostTrainingConfig(), SkillTokenPolicy(tiny(seed=9).head, policy.student, SCHEMA)
    )
    p3 = save_stage3(
        tmp_path / "s3.pt",
        alg,
        load_checkpoint(p2, "chip.stage2"),
        {},
        "navigation",
        None,
        {"prior_checkpoint": str(p2)},
        0,
    )
    from_s3 = SkillTokenPolicy.from_checkpoint(p3)
    torch.testing.assert_close(from_s3.head(hist, ctx, avail, drop=False), alg.token_head(hist, ctx, avail, drop=False))
    assert not torch.allclose(from_s3.head(hist, ctx, avail, drop=False), policy.head(hist, ctx, avail, drop=False))
    torch.testing.assert_close(from_s3.decode(hist, torch.arange(N)), policy.decode(hist, torch.arange(N)))
    torch.save({"kind": "chip.stage1", "schema_version": 1}, tmp_path / "s1.pt")
    with pytest.raises(CheckpointError, match="a skill-token policy loads"):
        SkillTokenPolicy.from_checkpoint(tmp_path / "s1.pt")


def test_post_training_act_stores_the_token_it_decodes():
    """``PostTraining.act(obs)``: the action is D_ψ of the stored token, at the newest history frame."""
    from chip.algorithms.post_training import PostTraining, PostTrainingConfig, TaskCritic, TaskCriticConfig

    policy = tiny()
    critic = TaskCritic({"privileged": 2}, TaskCriticConfig(d_model=8, n_layers=1, n_heads=2, d_ff=16, head=[8]))
    alg = PostTraining(
        policy.head,
        critic,
        PostTrainingConfig(num_steps_per_env=1),
        SkillTokenPolicy(InteractionPrior(policy.head.cfg, SCHEMA).eval(), policy.student, SCHEMA),
    )
    ctx, avail = random_context()
    hist = torch.randn(N, H, P)
    obs = {
        "proprio_history": hist.flatten(1),
        "context": pack_context(ctx, avail, SCHEMA),
        "privileged": torch.zeros(N, 2),
    }
    actions = alg.act(obs, torch.Generator().manual_seed(0))
    alg.process_env_step(torch.zeros(N), torch.zeros(N, dtype=torch.bool), torch.zeros(N, dtype=torch.bool))
    tokens = alg.storage.tokens[0]
    torch.testing.assert_close(actions, policy.student.decode(hist[:, -1], tokens))
    torch.testing.assert_close(alg.storage.hist[0], hist)


def test_one_goal_tensor_per_refresh_feeds_the_critic_and_the_policy(monkeypatch):
    """A real task env (C MuJoCo): each observation refresh builds the goal once (``TaskCommand.next_target``), the
    critic's ``goal`` group and the policy's context goal tokens are that tensor, and it is the goal of the state
    observed (phase 0: the planar goal of ``nav_goal_xy``, phase 1: the object's 3-D target)."""
    from chip.context import goal as goal_module
    from chip.context import observe
    from chip.envs.tasks import command as task_command
    from chip.envs.tasks.command import RELOC
    from chip.envs.tasks.config import TaskEnvConfig
    from chip.envs.tasks.env import make_task_env

    env = make_task_env(
        "compositional",
        TaskEnvConfig(scenes=["room_000"], pool_points=256),
        2,
        "cpu",
        0,
        context=(SCHEMA, BPS(), None),
        history=2,
    )
    # the s^prop history group: the core's history_length of the common proprio term, the current frame last
    assert env.obs_schema["proprio_history"] == {"terms": ["proprio"], "size": 2 * env.obs_schema["proprio"]["size"]}
    first = env.get_observations()
    torch.testing.assert_close(first["proprio_history"], first["proprio"].repeat(1, 2))  # a new episode: filled
    calls = {"command": 0, "observer": 0}

    def counted(key, func):
        def wrapper(*args, **kwargs):
            calls[key] += 1
            return func(*args, **kwargs)

        return wrapper

    monkeypatch.setattr(task_command, "human_goal", counted("command", goal_module.human_goal))
    monkeypatch.setattr(observe, "human_goal", counted("observer", goal_module.human_goal))
    monkeypatch.setattr(observe, "object_goal", counted("observer", goal_module.object_goal))
    calls["heightmap"] = 0
    sim_class = type(env.sim)
    monkeypatch.setattr(sim_class, "_cast_heightmap", counted("heightmap", sim_class._cast_heightmap))
    obs, *_ = env.step(torch.zeros(2, env.num_actions))
    # one goal build per refresh, none inside the context observer; one heightmap cast for the critic's height
    # group and the context's height token
    assert calls == {"command": 1, "observer": 0, "heightmap": 1}
    torch.testing.assert_close(unpack_context(obs["context"], SCHEMA)[0]["height"].flatten(1), obs["height"])
    torch.testing.assert_close(obs["proprio_history"], torch.cat((first["proprio"], obs["proprio"]), -1))
    cmd = env.command
    cmd.phase[1] = RELOC  # env 1 in the relocation phase from now on
    obs = env.reset_and_observe(torch.zeros(0, dtype=torch.long))  # a refresh, no reset
    assert calls == {"command": 2, "observer": 0, "heightmap": 2}
    env.heightmap(), env.heightmap()  # outside a refresh: cast afresh on each call
    assert calls["heightmap"] == 4
    sim = env.sim
    want = torch.stack(
        (
            goal_module.human_goal(sim.root_pos, sim.root_quat, cmd.nav_goal_xy())[0],
            goal_module.object_goal(sim.root_pos, sim.root_quat, cmd.target)[1],
        )
    )
    torch.testing.assert_close(obs["goal"], want)
    ctx, avail = unpack_context(obs["context"], SCHEMA)
    torch.testing.assert_close(ctx["human_goal"] + ctx["object_goal"], obs["goal"])
    assert avail[:, SCHEMA.index("human_goal")].tolist() == [True, False]
    assert avail[:, SCHEMA.index("object_goal")].tolist() == [False, True]
