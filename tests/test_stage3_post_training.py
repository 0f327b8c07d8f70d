"""Stage-III post-training: CFG and KL against hand references, frozen parts, one PPO update (tiny, pure torch)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from chip.algorithms.post_training import (
    PostTraining,
    PostTrainingConfig,
    TaskCritic,
    TaskCriticConfig,
    categorical_kl,
    reference_log_probs,
)
from chip.context import ContextSchema
from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent
from chip.models.vq import VQConfig

SCHEMA = ContextSchema()
B, H, P, K = 6, 2, 7, 8


def tiny_prior(seed: int = 0) -> InteractionPrior:
    torch.manual_seed(seed)
    cfg = PriorConfig(
        prop_dim=P,
        history=H,
        n_codes=K,
        d_model=16,
        n_layers=1,
        n_heads=2,
        d_ff=32,
        tokenizer_hidden=16,
        obs_normalization=False,
    )
    return InteractionPrior(cfg, SCHEMA).eval()


def inputs(seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    ctx = {n: torch.randn(B, *SCHEMA.shape(n), generator=g) for n in SCHEMA.names}
    avail = torch.rand(B, len(SCHEMA.names), generator=g) > 0.3
    return torch.randn(B, H, P, generator=g), ctx, avail


def only(avail: torch.Tensor, name: str) -> torch.Tensor:
    keep = torch.zeros_like(avail)
    keep[:, SCHEMA.index(name)] = True
    return keep


def test_cfg_with_one_active_modality_and_unit_weight_is_the_conditional_prior():
    prior, (hist, ctx, _) = tiny_prior(), inputs()
    avail = only(torch.zeros(B, len(SCHEMA.names), dtype=torch.bool), "human_goal")
    ref = reference_log_probs(prior, hist, ctx, avail, guidance_weight=1.0, use_context=True)
    assert torch.allclose(ref, F.log_softmax(prior(hist, ctx, avail, drop=False), -1), atol=1e-5)


def test_cfg_reference_matches_a_hand_computation_and_the_unconditional_ablation():
    prior, (hist, ctx, avail) = tiny_prior(), inputs()
    w = 1.5
    uncond = prior(hist, ctx, torch.zeros_like(avail), drop=False)
    expect = uncond.clone()
    for name in SCHEMA.names:  # ℓ_uncond + Σ_{m active} w (ℓ_m − ℓ_uncond), each ℓ_m its own pass
        lm = prior(hist, ctx, only(avail, name), drop=False)
        expect += w * avail[:, SCHEMA.index(name), None] * (lm - uncond)
    got = reference_log_probs(prior, hist, ctx, avail, w, use_context=True)
    assert torch.allclose(got, F.log_softmax(expect, -1), atol=1e-5)
    assert torch.allclose(
        reference_log_probs(prior, hist, ctx, avail, w, use_context=False), F.log_softmax(uncond, -1), atol=1e-6
    )


def test_categorical_kl_exact_and_zero_at_equality():
    p, q = torch.tensor([[0.7, 0.2, 0.1]]), torch.tensor([[0.2, 0.5, 0.3]])
    hand = sum(a * torch.log(torch.tensor(a / b)) for a, b in zip((0.7, 0.2, 0.1), (0.2, 0.5, 0.3)))  # KL(p ‖ q)
    assert torch.allclose(categorical_kl(p.log(), q.log()), hand[None])
    prior, (hist, ctx, avail) = tiny_prior(), inputs()
    ref = reference_log_probs(prior, hist, ctx, avail, 1.5, True)
    assert categorical_kl(ref, ref).abs().max() < 1e-6


def tensors(m) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in [*m.named_parameters(), *m.named_buffers()]}


def make_alg(kl_coef: float = 0.01):
    prior = tiny_prior()
    critic = TaskCritic(
        {"privileged": 5, "goal": 10}, TaskCriticConfig(d_model=16, n_layers=1, n_heads=2, d_ff=32, head=[16])
    )
    cfg = PostTrainingConfig(
        num_steps_per_env=3, minibatch_size=6, num_learning_epochs=2, learning_rate=1e-3, kl_coef=kl_coef
    )
    return PostTraining(prior, critic, cfg)


def fill_rollout(alg, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    for t in range(alg.cfg.num_steps_per_env):
        hist, ctx, avail = inputs(seed + t)
        cobs = {"privileged": torch.randn(B, 5, generator=g), "goal": torch.randn(B, 10, generator=g)}
        alg.act_tokens(hist, ctx, avail, cobs, g)
        alg.process_env_step(
            torch.randn(B, generator=g), torch.rand(B, generator=g) < 0.2, torch.zeros(B, dtype=torch.bool)
        )
    alg.compute_returns(cobs)


def test_policy_starts_as_the_prior_and_frozen_parts_get_no_gradient():
    alg = make_alg()
    student = VQStudent(
        StudentConfig(obs_dim=4, prop_dim=P, encoder_hidden=(8,), decoder_hidden=(8,), vq=VQConfig(n_codes=K, dim=4))
    ).requires_grad_(False)
    hist, ctx, avail = inputs()
    # equal weights; the frozen prior may take torch's no-grad transformer fast path, hence float-level tolerance
    assert torch.allclose(
        alg.token_head(hist, ctx, avail, drop=False), alg.prior(hist, ctx, avail, drop=False), atol=1e-5
    )
    prior_before = tensors(alg.prior)
    student_before = tensors(student)
    policy_before = tensors(alg.token_head)
    fill_rollout(alg)
    tokens = alg.storage.tokens[0]
    student.decode(hist[:, -1], tokens)  # decoding the sampled tokens, as the stage does
    stats = alg.update()
    assert stats["kl_prior"] > 0 and {"surrogate", "value", "entropy"} <= set(stats)
    assert all(p.grad is None and not p.requires_grad for p in alg.prior.parameters())
    assert all(p.grad is None for p in student.parameters())
    assert all(torch.equal(v, prior_before[k]) for k, v in tensors(alg.prior).items())
    assert all(torch.equal(v, student_before[k]) for k, v in tensors(student).items())  # codebook included
    assert any(not torch.equal(v, policy_before[k]) for k, v in tensors(alg.token_head).items())  # π_φ trains


def test_kl_term_pulls_the_policy_to_the_reference():
    """With zero rewards the PPO term vanishes in expectation; the KL term must dominate and shrink the KL."""
    alg = make_alg(kl_coef=1.0)
    alg.cfg.value_loss_coef = 0.0
    hist, ctx, avail = inputs()
    ref = reference_log_probs(alg.prior, hist, ctx, avail, 1.5, True)
    kl0 = categorical_kl(F.log_softmax(alg.token_head(hist, ctx, avail, drop=False), -1), ref).mean()
    opt = torch.optim.Adam(alg.token_head.parameters(), lr=1e-2)
    for _ in range(30):
        loss, _ = alg.loss(
            hist,
            ctx,
            avail,
            {"privileged": torch.zeros(B, 5), "goal": torch.zeros(B, 10)},
            torch.zeros(B, dtype=torch.long),
            torch.zeros(B),
            torch.zeros(B),
            torch.zeros(B),
            torch.zeros(B),
            ref,
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    kl1 = categorical_kl(F.log_softmax(alg.token_head(hist, ctx, avail, drop=False), -1), ref).mean()
    assert kl1 < 0.2 * kl0


def test_no_prior_pass_without_the_kl_term():
    alg = make_alg(kl_coef=0.0)
    alg.prior.forward = None  # any prior call would fail
    fill_rollout(alg)
    assert alg.storage.ref_log_prob is None
    assert alg.update()["kl_prior"] == 0.0


def test_returns_bootstrap_time_outs_and_stop_at_dones():
    alg = make_alg()
    alg.cfg.gamma, alg.cfg.lam = 0.5, 1.0
    fill_rollout(alg)
    st = alg.storage
    st.values.zero_()
    st.rewards.fill_(1.0)
    st.dones.zero_()
    st.dones[1] = 1.0
    critic_zero = {"privileged": torch.zeros(B, 5), "goal": torch.zeros(B, 10)}
    alg.critic.head[-1].weight.data.zero_()
    alg.critic.head[-1].bias.data.zero_()
    alg.compute_returns(critic_zero)
    assert torch.allclose(st.returns[1], torch.ones(B)) and torch.allclose(st.returns[0], torch.full((B,), 1.5))


def test_time_outs_are_bootstrapped_with_the_value():
    alg = make_alg()
    hist, ctx, avail = inputs()
    cobs = {"privileged": torch.randn(B, 5), "goal": torch.randn(B, 10)}
    alg.act_tokens(hist, ctx, avail, cobs)
    time_out = torch.tensor([True, False] * (B // 2))
    alg.process_env_step(torch.ones(B), time_out, time_out)
    st = alg.storage
    assert torch.allclose(st.rewards[0], 1.0 + alg.cfg.gamma * st.values[0] * time_out.float())
