"""Stage-III wiring guards (issue 30 §3), each against a hand computation or known outcomes, tiny sizes on the CPU.

- Rollouts: tokens are sampled from softmax(π_φ logits) at temperature 1 and the stored log-prob is that
  distribution's; π_φ reads the full δ (no modality dropout) while acting and updating, so the update's first
  mini-batch has ratio 1; the stored KL reference is the hand CFG of the *frozen* prior at
  ``post_training.guidance_weight``, also after π_φ moved.
- One update is the hand-computed PPO step: every gradient the optimizer received (AdamW's first moment after one
  step is (1 − β₁)·g) = ∇ of the clipped surrogate + c_v · clipped value loss − c_H · entropy + λ_KL · KL(π ‖ p_cfg)
  on hand GAE advantages, with clipped ratios and values of both signs.
- ``chip.stages.stage3.train`` end to end: at iteration 0 π_φ is the Stage-II prior (its log-probs = the
  checkpoint's prior on the env's observation groups), the references are the checkpoint prior's CFG at
  ``post_training.guidance_weight=2``, the actions are D_ψ of the current ``proprio`` frame, and the critic reads
  exactly the paper's inputs (privileged state, target, heightmap) of the step acted on.
- The evaluation (``chip.eval.tasks.rollouts``, the tasks' outcomes, ``TaskCommand.compute_metrics``) on
  hand-built episodes of a stand-in env with known Succ / Dist / Coll / Fail.

The mutations each test catches: docs/stage3.md, "Wiring guards".
"""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from chip.algorithms.post_training import PostTraining, PostTrainingConfig, TaskCritic, TaskCriticConfig
from chip.context import ContextSchema
from chip.models.prior import InteractionPrior, PriorConfig

SCHEMA = ContextSchema(names=("height", "human_goal", "object_goal"), height=(2, 2))
H, P, K = 2, 5, 8
CRITIC = {"privileged": 5, "goal": 10, "height": 4}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny tensors: one intra-op thread is ~5x faster than two on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def tiny_prior(p_mask: float = 0.3, sharp: float = 1.0) -> InteractionPrior:
    """A random prior with modality dropout (so that dropout left on would show); ``sharp`` scales its logits."""
    torch.manual_seed(0)
    prior = InteractionPrior(
        PriorConfig(
            prop_dim=P,
            history=H,
            n_codes=K,
            d_model=16,
            n_layers=1,
            n_heads=2,
            d_ff=32,
            tokenizer_hidden=16,
            p_mask=p_mask,
        ),
        SCHEMA,
    )
    with torch.no_grad():
        prior.head[1].weight.mul_(sharp)
    return prior


def make_alg(prior: InteractionPrior | None = None, **cfg) -> PostTraining:
    torch.manual_seed(1)
    critic = TaskCritic(CRITIC, TaskCriticConfig(d_model=16, n_layers=1, n_heads=2, d_ff=32, head=[16]))
    base = dict(num_steps_per_env=3, minibatch_size=10**6, num_learning_epochs=1, learning_rate=1e-3)
    return PostTraining(prior or tiny_prior(), critic, PostTrainingConfig(**{**base, **cfg}))


def inputs(n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    ctx = {m: torch.randn(n, *SCHEMA.shape(m), generator=g) for m in SCHEMA.names}
    avail = torch.rand(n, len(SCHEMA.names), generator=g) < 0.7
    cobs = {k: torch.randn(n, w, generator=g) for k, w in CRITIC.items()}
    return torch.randn(n, H, P, generator=g), ctx, avail, cobs


def hand_cfg(prior, hist, ctx, avail, w: float) -> torch.Tensor:
    """log softmax(ℓ_uncond + Σ_{m: δ_m} w (ℓ_m − ℓ_uncond)), one prior pass per modality, no dropout."""
    with torch.no_grad():
        uncond = prior(hist, ctx, torch.zeros_like(avail), drop=False)
        out = uncond.clone()
        for i in range(avail.shape[1]):
            alone = torch.zeros_like(avail)
            alone[:, i] = avail[:, i]
            out += w * avail[:, i, None] * (prior(hist, ctx, alone, drop=False) - uncond)
        return F.log_softmax(out, -1)


def record_delta(module: InteractionPrior) -> list[torch.Tensor]:
    """Every δ the module's tokenizer reads, in call order."""
    seen: list[torch.Tensor] = []
    module.tokenizer.register_forward_hook(lambda mod, args, out: seen.append(args[1].clone()))
    return seen


# ------------------------------------------------------------------------------------------- rollout
def test_tokens_are_sampled_at_temperature_one_and_stored_with_their_log_prob():
    """4 inputs, 3000 rows each: the token frequencies are softmax(π_φ logits) (T = 1; T = 0.5 would move some
    probability by > 0.1, T = 2 too), the stored log-prob is that softmax at the sampled token, recomputed here."""
    alg = make_alg(tiny_prior(sharp=4.0))
    hist, ctx, avail, cobs = inputs(4, seed=1)
    rep = lambda x: x.repeat_interleave(3000, 0)  # noqa: E731
    g = torch.Generator().manual_seed(2)
    tokens = alg.act_tokens(
        rep(hist), {k: rep(v) for k, v in ctx.items()}, rep(avail), {k: rep(v) for k, v in cobs.items()}, g
    )
    alg.process_env_step(torch.zeros(12000), torch.zeros(12000, dtype=torch.bool), torch.zeros(12000, dtype=torch.bool))
    with torch.no_grad():
        logits = alg.token_head(hist, ctx, avail, drop=False)
    p = torch.softmax(logits, -1)  # (4, K)
    for other in (0.5, 2.0):  # the test tells temperatures apart
        assert float((torch.softmax(logits / other, -1) - p).abs().max()) > 0.1
    freq = torch.stack([torch.bincount(t, minlength=K).float() / 3000 for t in tokens.view(4, 3000)])
    assert float((freq - p).abs().max()) < 0.045, (freq, p)
    torch.testing.assert_close(
        alg.storage.log_prob[0], rep(p.log()).gather(-1, tokens[:, None])[:, 0], atol=1e-5, rtol=0
    )


def fill(alg: PostTraining, n: int = 8, seed: int = 10) -> list[tuple]:
    """One rollout of ``alg.cfg.num_steps_per_env`` steps on random inputs; the inputs of every step."""
    g = torch.Generator().manual_seed(seed)
    steps = []
    for t in range(alg.cfg.num_steps_per_env):
        hist, ctx, avail, cobs = inputs(n, seed + t)
        alg.act_tokens(hist, ctx, avail, cobs, g)
        alg.process_env_step(
            torch.randn(n, generator=g), torch.rand(n, generator=g) < 0.25, torch.rand(n, generator=g) < 0.1
        )
        steps.append((hist, ctx, avail, cobs))
    alg.compute_returns(inputs(n, seed + 99)[3])
    return steps


def test_the_policy_reads_the_full_context_and_the_update_starts_at_ratio_one():
    """p_mask = 0.9: π_φ's tokenizer reads exactly the given δ while acting and in the update; the stored
    log-probs are π_φ's on those inputs (recomputed), so the first mini-batch's ratios are all 1: surrogate =
    −mean(A) of that mini-batch, nothing clipped. π_φ's s^prop normaliser stays frozen (eval mode)."""
    alg = make_alg(tiny_prior(p_mask=0.9), num_learning_epochs=2, minibatch_size=12)
    seen = record_delta(alg.token_head)
    norm = {k: v.clone() for k, v in alg.token_head.prop_norm.state_dict().items()}
    steps = fill(alg)
    assert len(seen) == len(steps) and all(torch.equal(a, s[2]) for a, s in zip(seen, steps, strict=True))
    st = alg.storage
    for t, (hist, ctx, avail, _) in enumerate(steps):
        with torch.no_grad():
            logp = F.log_softmax(alg.token_head(hist, ctx, avail, drop=False), -1)
        torch.testing.assert_close(st.log_prob[t], logp.gather(-1, st.tokens[t, :, None])[:, 0], atol=1e-5, rtol=0)
    seen.clear()
    first = {}
    loss = alg.loss

    def recording(*args):
        out = loss(*args)
        if not first:
            first.update(avail=args[2], advantages=args[8], parts=out[1])
        return out

    alg.loss = recording
    alg.update()
    assert len(seen) == 4  # 2 mini-batches x 2 epochs
    given = st.avail.flatten(0, 1)
    for epoch in range(2):  # each epoch's mini-batches cover the rollout's δ once, none dropped
        assert torch.equal(seen[2 * epoch].sum(0) + seen[2 * epoch + 1].sum(0), given.sum(0))
    assert torch.equal(seen[0], first["avail"])  # the first mini-batch: no δ dropped
    torch.testing.assert_close(first["parts"]["surrogate"], -first["advantages"].mean(), atol=1e-6, rtol=0)
    assert float(first["parts"]["ratio_clipped"]) == 0.0
    assert all(torch.equal(v, norm[k]) for k, v in alg.token_head.prop_norm.state_dict().items())


def test_the_stored_reference_is_the_frozen_priors_cfg_at_the_configured_weight():
    """w = 2.5: every stored reference = the hand CFG of the prior, also in a second rollout after π_φ was
    updated away from it; ``prior_context=false``: the unconditional prior."""
    prior = tiny_prior()
    frozen = copy.deepcopy(prior).eval()
    alg = make_alg(prior, guidance_weight=2.5, kl_coef=1.0, learning_rate=1e-2)
    for rollout in range(2):
        steps = fill(alg, seed=10 + 20 * rollout)
        for t, (hist, ctx, avail, _) in enumerate(steps):
            torch.testing.assert_close(
                alg.storage.ref_log_prob[t],
                hand_cfg(frozen, hist, ctx, avail, 2.5),
                atol=1e-5,
                rtol=0,
                msg=f"rollout {rollout}, step {t}",
            )
        alg.update()
    hist, ctx, avail, _ = steps[0]
    with torch.no_grad():
        moved = F.log_softmax(alg.token_head(hist, ctx, avail, drop=False), -1)
        assert float((moved - F.log_softmax(frozen(hist, ctx, avail, drop=False), -1)).abs().max()) > 1e-3  # π_φ moved
    alg = make_alg(tiny_prior(), prior_context=False)
    steps = fill(alg)
    for t, (hist, ctx, avail, _) in enumerate(steps):
        with torch.no_grad():
            uncond = F.log_softmax(frozen(hist, ctx, torch.zeros_like(avail), drop=False), -1)
        torch.testing.assert_close(alg.storage.ref_log_prob[t], uncond, atol=1e-5, rtol=0)


def test_the_skill_token_policy_acts_with_a_frozen_head():
    """``SkillTokenPolicy`` (what eval and export run) given a head in training mode: acting 20 times leaves the
    head's weights and s^prop normaliser unchanged, and the argmax tokens are those of a frozen copy's logits on
    the full δ (no dropout at p_mask = 0.9)."""
    from chip.context.packing import pack_context
    from chip.models.student import StudentConfig, VQStudent
    from chip.policies.skill_token import SkillTokenPolicy

    head = tiny_prior(p_mask=0.9, sharp=4.0).train()
    frozen = copy.deepcopy(head).eval()
    student = VQStudent(
        StudentConfig(obs_dim=3, prop_dim=P, encoder_hidden=(8,), decoder_hidden=(8,), n_codes=K, code_dim=2)
    )
    policy = SkillTokenPolicy(head, student, SCHEMA, temperature=0.0)
    before = {k: v.clone() for k, v in head.state_dict().items() if torch.is_tensor(v)}
    for seed in range(20):
        hist, ctx, avail, _ = inputs(16, seed)
        obs = {"proprio_history": hist.flatten(1) * 3.0 + 1.0, "context": pack_context(ctx, avail, SCHEMA)}
        with torch.no_grad():
            want = frozen(obs["proprio_history"].view(16, H, P), ctx, avail, drop=False).argmax(-1)
            got = student.decode(obs["proprio_history"].view(16, H, P)[:, -1], want)
        torch.testing.assert_close(policy.act(obs), got, atol=1e-6, rtol=0, msg=f"call {seed}")
    assert all(torch.equal(v, before[k]) for k, v in head.state_dict().items() if torch.is_tensor(v))


# ------------------------------------------------------------------------------------------- update
def hand_gae(rewards, dones, values, last_value, gamma, lam):
    """Returns (T, N) by the GAE recursion, written out per step."""
    t_max = rewards.shape[0]
    adv, returns, next_v, run = torch.zeros_like(values), torch.zeros_like(values), last_value, 0.0
    for t in range(t_max - 1, -1, -1):
        nd = 1.0 - dones[t]
        delta = rewards[t] + gamma * nd * next_v - values[t]
        run = delta + gamma * lam * nd * run
        adv[t], returns[t], next_v = run, run + values[t], values[t]
    return returns, adv


def test_one_update_is_the_hand_computed_ppo_step():
    """One mini-batch, one epoch, clipping of the gradient norm off. The stored old log-probs and values are moved
    (as after earlier epochs) so that ratios and values are clipped on both sides; the hand loss on copies taken
    before the update: −mean min(r A, clip(r, 1 ± ε) A) + c_v mean max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²)
    − c_H H(π) + λ_KL KL(π ‖ p_cfg), A = normalised hand GAE. Every policy and critic gradient must match."""
    alg = make_alg(kl_coef=0.3, entropy_coef=0.01, value_loss_coef=0.5, max_grad_norm=1e9, num_steps_per_env=4)
    last = inputs(8, 77)[3]
    g = torch.Generator().manual_seed(3)
    steps = []
    for t in range(4):
        hist, ctx, avail, cobs = inputs(8, 40 + t)
        alg.act_tokens(hist, ctx, avail, cobs, g)
        alg.process_env_step(
            torch.randn(8, generator=g), torch.rand(8, generator=g) < 0.25, torch.zeros(8, dtype=torch.bool)
        )
        steps.append((hist, ctx, avail, cobs))
    st = alg.storage
    values0 = st.values.clone()
    alg.compute_returns(last)
    st.log_prob += 0.5 * torch.randn(st.log_prob.shape, generator=g)  # ratios away from 1
    st.values += 0.6 * torch.randn(st.values.shape, generator=g)  # old values away from V
    ref_policy, ref_critic = copy.deepcopy(alg.token_head), copy.deepcopy(alg.critic)
    old_lp, old_v, tokens, ref = st.log_prob.clone(), st.values.clone(), st.tokens.clone(), st.ref_log_prob.clone()
    alg.update()

    c = alg.cfg
    with torch.no_grad():
        returns, adv = hand_gae(st.rewards, st.dones, values0, ref_critic(last)[:, 0], c.gamma, c.lam)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    cat = lambda i: torch.cat([s[i] for s in steps])  # noqa: E731
    hist, avail = cat(0), cat(2)
    ctx = {m: torch.cat([s[1][m] for s in steps]) for m in SCHEMA.names}
    cobs = {k: torch.cat([s[3][k] for s in steps]) for k in CRITIC}
    f = lambda x: x.flatten(0, 1)  # noqa: E731
    logp_all = F.log_softmax(ref_policy(hist, ctx, avail, drop=False), -1)
    ratio = torch.exp(logp_all.gather(-1, f(tokens)[:, None])[:, 0] - f(old_lp))
    a, eps = f(adv), c.clip_param
    clipped = ratio.clamp(1 - eps, 1 + eps)
    assert bool(((ratio > 1 + eps) & (a > 0)).any() and ((ratio < 1 - eps) & (a < 0)).any())  # both clip branches
    surrogate = -torch.where(a >= 0, torch.minimum(ratio, clipped), torch.maximum(ratio, clipped)).mul(a).mean()
    v, v_old, ret = ref_critic(cobs)[:, 0], f(old_v), f(returns)
    v_clip = v_old + (v - v_old).clamp(-eps, eps)
    assert bool(((v - v_old).abs() > eps).any())
    value_loss = torch.maximum((v - ret).square(), (v_clip - ret).square()).mean()
    p = logp_all.exp()
    entropy = -(p * logp_all).sum(-1).mean()
    kl = (p * (logp_all - f(ref))).sum(-1).mean()
    (surrogate + 0.5 * value_loss - 0.01 * entropy + 0.3 * kl).backward()
    for name, model, hand in (("policy", alg.token_head, ref_policy), ("critic", alg.critic, ref_critic)):
        for (k, param), ref_param in zip(model.named_parameters(), hand.parameters(), strict=True):
            state = alg.optimizer.state.get(param, {})
            got = state["exp_avg"] / 0.1 if "exp_avg" in state else torch.zeros_like(param)  # AdamW β₁ = 0.9
            want = ref_param.grad if ref_param.grad is not None else torch.zeros_like(param)
            torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-4, msg=f"{name}.{k}")


# ------------------------------------------------------------------------------------------- stage3.train
PAPER_CRITIC_INPUTS = {"privileged": 200, "goal": 10, "height": 256}  # supp.: privileged state, target, heightmap


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    """``chip.stages.stage3.train`` on a tiny random Stage-II checkpoint (navigation, 4 envs, 2 iterations of 4 steps,
    ``post_training.guidance_weight=2``), recording per step the env's observations, the actions and what
    ``act_tokens`` kept."""
    from test_stage3_cli import TINY, tiny_stage2_checkpoint
    from test_stage3_untrained import compose_run

    root = tmp_path_factory.mktemp("s3")
    ckpt2 = tiny_stage2_checkpoint(root / "s2")
    steps: list[dict] = []
    act = PostTraining.act

    def recording(self, obs, generator=None):
        seen = obs.clone()
        actions = act(self, obs, generator)
        s = self._step
        steps.append(
            {
                "obs": seen,
                "actions": actions.clone(),
                "tokens": s["tokens"].clone(),
                "log_prob": s["log_prob"].clone(),
                "ref": s["ref"].clone(),
                "critic_obs": {k: v.clone() for k, v in s["critic_obs"].items()},
            }
        )
        return actions

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(PostTraining, "act", recording)
        compose_run(
            "train_stage3",
            [
                "stage=3",
                "task=navigation",
                f"prior_checkpoint={ckpt2}",
                f"run_dir={root / 'run'}",
                *TINY,
                "post_training.guidance_weight=2.0",
            ],
        )
    return {"ckpt2": ckpt2, "steps": steps, "ckpt": root / "run" / "model_1.pt"}


def stage2_parts(path):
    from chip.policies.skill import load_stage2_models
    from chip.utils.checkpoint import load_checkpoint

    return load_stage2_models(load_checkpoint(path, "chip.stage2"), "cpu")


def head_inputs(obs, schema, history: int):
    """(history (N, H, P), context, δ) unpacked here from the env's observation groups."""
    from chip.context.packing import unpack_context

    flat = obs["proprio_history"]
    return (flat.view(flat.shape[0], history, -1), *unpack_context(obs["context"], schema))


def test_stage3_train_starts_from_the_prior_and_stores_its_cfg_reference(trained):
    """Iteration 0 (4 steps): the stored log-probs are those of the Stage-II checkpoint's prior (loaded here, no
    dropout, T = 1) on the env's observation groups — π_φ is a copy, not a fresh network. Both iterations: the
    stored KL reference is the hand CFG of the checkpoint's prior at w = 2 (``post_training.guidance_weight``), the
    frozen one, also after π_φ moved; π_φ did move, and its s^prop normaliser is the prior's (eval mode)."""
    from chip.utils.checkpoint import load_checkpoint

    student, prior, _, schema = stage2_parts(trained["ckpt2"])
    steps = trained["steps"]
    assert len(steps) == 8  # 2 iterations x 4 steps
    for t, s in enumerate(steps):
        hist, ctx, avail = head_inputs(s["obs"], schema, prior.cfg.history)
        assert bool(avail.any())
        if t < 4:
            with torch.no_grad():
                logp = F.log_softmax(prior(hist, ctx, avail, drop=False), -1)
            torch.testing.assert_close(
                s["log_prob"],
                logp.gather(-1, s["tokens"][:, None])[:, 0],
                atol=1e-5,
                rtol=0,
                msg=f"step {t}: π_φ at iteration 0 is not the prior",
            )
        torch.testing.assert_close(
            s["ref"], hand_cfg(prior, hist, ctx, avail, 2.0), atol=1e-5, rtol=0, msg=f"step {t}: reference"
        )
    ckpt = load_checkpoint(trained["ckpt"], "chip.stage3")
    s2 = load_checkpoint(trained["ckpt2"], "chip.stage2")
    pol, pri = ckpt["policy_state_dict"], s2["prior_state_dict"]
    assert any(not torch.equal(pol[k], pri[k]) for k in pri if torch.is_tensor(pri[k]) and k.startswith("transformer"))
    assert all(torch.equal(pol[k], pri[k]) for k in pri if k.startswith("prop_norm"))


def test_stage3_train_acts_on_the_current_frame_and_the_critic_reads_the_papers_inputs(trained):
    """The executed action is D_ψ(s^prop_t, e_token) with s^prop_t the env's ``proprio`` group of that step; the
    critic's inputs are exactly privileged state, goal (target) and heightmap at their sizes, the groups of the
    step acted on, and the stored value is the critic's on them."""
    student, _, _, _ = stage2_parts(trained["ckpt2"])
    for t, s in enumerate(trained["steps"]):
        with torch.no_grad():
            want = student.decode(s["obs"]["proprio"], s["tokens"])
        torch.testing.assert_close(s["actions"], want, atol=1e-5, rtol=0, msg=f"step {t}: action")
        cobs = s["critic_obs"]
        assert {k: v.shape[-1] for k, v in cobs.items()} == PAPER_CRITIC_INPUTS
        for k, v in cobs.items():
            assert torch.equal(v, s["obs"][k]), f"step {t}: critic input {k} is not the acted-on step's"


# ------------------------------------------------------------------------------------------- evaluation
class ScriptedEnv:
    """The attributes ``chip.eval.tasks.rollouts`` reads, around a real task command on a stand-in sim
    (tests/test_stage3_tasks.py): ``script(wave, step, env)`` writes the sim state of every world for step ≥ 1
    (world i's episode ends at ``lengths[wave][i]``; after it, and in worlds a wave does not use, the script
    writes states that would change the outcome if they were counted), then the command computes its metrics."""

    def __init__(self, task: str, n: int, script, lengths) -> None:
        from test_stage3_tasks import command

        self.command, stand_in = command(task, n)
        self.sim, self.generator = stand_in.sim, stand_in.generator
        self.num_envs, self.device, self.dt = n, "cpu", stand_in.dt
        self.cfg = self.command.cfg  # the resolved TaskEnvConfig: success_radius, fall_height
        self.max_episode_length = 40
        self.failed = torch.zeros(n, dtype=torch.bool)
        self.script, self.lengths, self.wave, self.t = script, lengths, -1, 0

    def reset_and_observe(self, env_ids, scene_ids=None):
        self.wave, self.t = self.wave + 1, 0
        state = self.command.resample(torch.arange(self.num_envs))
        self.sim.root_pos[:] = state["root_pos"]
        if "object_pos" in state:
            self.sim.object_pos_w[:] = state["object_pos"]
        self.sim.contact_forces.zero_()
        return {}

    def step(self, actions):
        self.t += 1
        self.script(self.wave, self.t, self)
        self.command.compute_metrics(self.command.next_target())
        lengths = torch.tensor(self.lengths[self.wave] + [10**6] * (self.num_envs - len(self.lengths[self.wave])))
        return {}, torch.zeros(self.num_envs), self.t >= lengths, {}

    # helpers for scripts
    def at_target(self, i: int, dx: float, z: float = 0.75) -> None:
        """World i's base ``dx`` m (along x) from its navigation target, at height z."""
        self.sim.root_pos[i, :2] = self.command.target[i, :2] + torch.tensor([dx, 0.0])
        self.sim.root_pos[i, 2] = z

    def object_at(self, i: int, dx: float, dz: float = 0.0) -> None:
        """World i's object ``dx`` m (along x) and ``dz`` m above its target."""
        self.sim.object_pos_w[i, self.command.object_index[i]] = self.command.target[i] + torch.tensor([dx, 0.0, dz])

    def force(self, i: int, body: str, newton: float) -> None:
        from chip.robot import g1

        self.sim.contact_forces[i, g1.BODY_NAMES.index(body), 1] = newton


class NoPolicy:
    def act(self, obs, generator=None):
        return torch.zeros(1)


def navigation_script(wave: int, t: int, env: ScriptedEnv) -> None:
    """Wave 0 (4 worlds): 0 walks 1.0 → 0.1 m (step 9, inside 0.15 m), then 0.5 m away at step 10, pushing a
    hand (1.5 N) at steps 1-3 and a foot (5 N) always; 1 stops at 0.16 m (just outside) with a 0.9 N hand push,
    ends at step 6; 2 reaches 0.10 m at step 3 but its base drops to 0.19 m at step 4, ends at 5; 3 keeps its
    base at 0.2 m (not below: no fall), reaches 0.14 m at step 10. Wave 1 (2 of the 4 worlds): 0 stays 2 m away,
    ends at 4; 1 reaches 0.05 m at step 2, ends at 3; worlds 2, 3 are unused."""
    bad = lambda i: (env.at_target(i, 0.0, z=0.1), env.force(i, "left_wrist_yaw_link", 50.0))  # noqa: E731
    if wave == 0:
        env.at_target(0, max(1.0 - 0.1 * t, 0.1) if t < 10 else 0.5)
        env.force(0, "left_wrist_yaw_link", 1.5 if t <= 3 else 0.0)
        env.force(0, "left_ankle_roll_link", 5.0)
        if t <= 6:
            env.at_target(1, max(1.0 - 0.2 * t, 0.16))
            env.force(1, "right_wrist_yaw_link", 0.9)
        else:
            bad(1)
        if t <= 5:
            env.at_target(2, 0.1 if t >= 3 else 0.6, z=0.19 if t == 4 else 0.75)
        else:
            bad(2)
        env.at_target(3, 0.14 if t == 10 else 0.8, z=0.2)
    else:
        env.at_target(0, 2.0) if t <= 4 else bad(0)
        env.at_target(1, 0.05 if t >= 2 else 1.0) if t <= 3 else bad(1)
        bad(2), bad(3)


def test_navigation_eval_on_hand_built_episodes():
    """Succ = the 0.15 m region reached at some step and no fall (base below 0.2 m); Dist = the final base-target
    distance; Coll = frames with a non-foot body pushing furniture with > 1 N over the episode's frames; nothing
    after an episode's end or of an unused world counts; six episodes in two waves of four worlds."""
    from chip.eval.tasks import rollouts, summarize

    env = ScriptedEnv("navigation", 4, navigation_script, [[10, 6, 5, 10], [4, 3]])
    rows = rollouts(env, NoPolicy(), torch.arange(6) % 2, seed=0)
    assert [r["success"] for r in rows] == [True, False, False, True, False, True]
    assert [r["fell"] for r in rows] == [False, False, True, False, False, False]
    assert [r["steps"] for r in rows] == [10, 6, 5, 10, 4, 3]
    assert [r["nav_reached"] for r in rows] == [True, False, True, True, False, True]
    torch.testing.assert_close(
        torch.tensor([r["dist_m"] for r in rows]), torch.tensor([0.5, 0.16, 0.1, 0.14, 2.0, 0.05]), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(torch.tensor([r["coll"] for r in rows]), torch.tensor([0.3, 0, 0, 0, 0, 0.0]))
    s = summarize(rows)
    assert s["episodes"] == 6 and s["succ_pct"] == pytest.approx(50.0) and s["fail_pct"] == pytest.approx(100 / 6)
    assert s["dist_m"] == pytest.approx((0.5 + 0.16 + 0.1 + 0.14 + 2.0 + 0.05) / 6, abs=1e-5)
    assert s["coll"] == pytest.approx(0.05) and s["bad_world_pct"] == 0.0
    assert env.cfg.success_radius == 0.15 and env.cfg.fall_height == 0.2  # the episodes above were built for these


def relocation_script(wave: int, t: int, env: ScriptedEnv) -> None:
    """10 steps each. 0: the object ends 0.10 m from its target in xy but 0.5 m above it (xy counts); 1: passes
    0.05 m at step 5, ends 0.16 m away; 2: ends 0.12 m away but its base fell to 0.15 m at step 2 (up again after);
    3: ends 0.14 m away, base at 0.2 m."""
    for i in range(4):
        env.at_target(i, 3.0, z=0.75)
    env.object_at(0, 0.10 if t >= 8 else 0.6, dz=0.5)
    env.object_at(1, 0.05 if t == 5 else (0.16 if t >= 8 else 0.4))
    env.object_at(2, 0.12 if t >= 8 else 0.5)
    env.sim.root_pos[2, 2] = 0.15 if t == 2 else 0.75
    env.object_at(3, 0.14 if t >= 8 else 0.5)
    env.sim.root_pos[3, 2] = 0.2


def test_relocation_eval_on_hand_built_episodes():
    """Succ = the final object-target xy distance below 0.15 m and no fall; Dist = that final distance."""
    from chip.eval.tasks import rollouts, summarize

    env = ScriptedEnv("relocation", 4, relocation_script, [[10, 10, 10, 10]])
    rows = rollouts(env, NoPolicy(), torch.zeros(4, dtype=torch.long), seed=0)
    assert [r["success"] for r in rows] == [True, False, False, True]
    assert [r["fell"] for r in rows] == [False, False, True, False]
    torch.testing.assert_close(
        torch.tensor([r["dist_m"] for r in rows]), torch.tensor([0.10, 0.16, 0.12, 0.14]), atol=1e-5, rtol=0
    )
    s = summarize(rows)
    assert s["succ_pct"] == pytest.approx(50.0) and s["fail_pct"] == pytest.approx(25.0)


def compositional_script(wave: int, t: int, env: ScriptedEnv) -> None:
    """0: walks to its object (inside the reach radius at step 3), the object then ends 0.1 m from the target;
    1: the object ends 0.1 m from the target but the base never came within the reach radius."""
    cmd = env.command
    for i in range(2):
        obj = env.sim.object_pos_w[i, cmd.object_index[i]]
        reach = float(cmd.obj_radius[cmd.object_index[i]] + cmd.task_cfg.reach_margin)
        near = i == 0 and t >= 3
        env.sim.root_pos[i, :2] = obj[:2] + torch.tensor([reach - 0.05 if near else reach + 0.3, 0.0])
        env.sim.root_pos[i, 2] = 0.75
        if t >= 6:
            env.object_at(i, 0.1)


def test_compositional_eval_needs_both_phases():
    from chip.eval.tasks import rollouts

    env = ScriptedEnv("compositional", 2, compositional_script, [[8, 8]])
    rows = rollouts(env, NoPolicy(), torch.zeros(2, dtype=torch.long), seed=0)
    assert [r["nav_reached"] for r in rows] == [True, False]
    assert [r["success"] for r in rows] == [True, False]
    torch.testing.assert_close(torch.tensor([r["dist_m"] for r in rows]), torch.tensor([0.1, 0.1]), atol=1e-5, rtol=0)
