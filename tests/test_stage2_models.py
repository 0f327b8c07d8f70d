"""Stage-II models: EMA quantiser, VQ-VAE student, transformer prior and CFG (CPU, tiny sizes)."""

from __future__ import annotations

import torch

from chip.context import ContextSchema
from chip.models.prior import InteractionPrior, PriorConfig, guided_logits, modality_dropout
from chip.models.student import StudentConfig, VQStudent
from chip.models.vq import EMAQuantizer, VQConfig

SCHEMA = ContextSchema()


def tiny_prior(**kw) -> InteractionPrior:
    cfg = dict(prop_dim=12, history=5, n_codes=32, d_model=32, n_layers=2, n_heads=4, d_ff=64, tokenizer_hidden=32)
    return InteractionPrior(PriorConfig(**{**cfg, **kw}), SCHEMA)


def random_context(b: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    return {n: torch.randn(b, *SCHEMA.shape(n), generator=g) for n in SCHEMA.names}


def mixture(n: int, centres: torch.Tensor, std: float, g: torch.Generator) -> torch.Tensor:
    which = torch.randint(len(centres), (n,), generator=g)
    return centres[which] + std * torch.randn(n, centres.shape[1], generator=g)


def test_ema_codebook_converges_to_mixture_centres():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    centres = 3.0 * torch.randn(4, 8, generator=g)
    vq = EMAQuantizer(VQConfig(n_codes=4, dim=8, decay=0.99)).train()
    for _ in range(600):
        vq(mixture(256, centres, 0.1, g))
    d = torch.cdist(centres, vq.codebook)  # (4 centres, 4 codes)
    assert float(d.min(1).values.max()) < 0.03  # every centre has a code on it
    assert float(d.min(0).values.max()) < 0.03  # and every code sits on a centre
    out = vq.eval()(mixture(4096, centres, 0.1, g))
    assert int(out.codes_used) == 4 and abs(float(out.perplexity) - 4.0) < 0.1


def test_perplexity_and_codes_used():
    vq = EMAQuantizer(VQConfig(n_codes=8, dim=3)).eval()
    out = vq(vq.codebook[torch.tensor([0, 1, 2, 3, 0, 1, 2, 3])])
    assert torch.equal(out.codes, torch.tensor([0, 1, 2, 3, 0, 1, 2, 3]))
    assert int(out.codes_used) == 4 and abs(float(out.perplexity) - 4.0) < 1e-4


def test_straight_through_gradient_reaches_encoder():
    torch.manual_seed(0)
    cfg = StudentConfig(obs_dim=10, prop_dim=6, encoder_hidden=(16,), decoder_hidden=(16,), vq=VQConfig(16, 4))
    student = VQStudent(cfg).train()
    obs, prop = torch.randn(64, 10), torch.randn(64, 6)
    student(obs, prop)  # the first training batch initialises the codebook
    codebook = student.quantizer.codebook.clone()  # before this step's EMA update
    action, vq = student(obs, prop)
    torch.testing.assert_close(vq.z_q, codebook[vq.codes])  # forward: the code vectors
    action.square().sum().backward()  # the decoder loss alone (no commitment term)
    enc_grad = student.encoder[0].weight.grad
    assert enc_grad is not None and float(enc_grad.abs().sum()) > 0


def test_commitment_loss_pulls_encoder_towards_codes():
    torch.manual_seed(0)
    vq = EMAQuantizer(VQConfig(n_codes=4, dim=3, beta=0.25)).eval()
    z = torch.randn(5, 3, requires_grad=True)
    out = vq(z)
    e = vq.lookup(out.codes)
    torch.testing.assert_close(out.commit_loss, 0.25 * (z - e).square().sum(-1).mean())
    out.commit_loss.backward()
    torch.testing.assert_close(z.grad, 0.25 * 2 * (z - e).detach() / 5)


def test_dead_code_gets_restarted():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    vq = EMAQuantizer(VQConfig(n_codes=4, dim=2, decay=0.9, dead_threshold=1.0)).train()
    data = lambda: torch.randn(128, 2, generator=g)  # noqa: E731
    vq(data())  # k-means++ init on the data
    with torch.no_grad():
        vq.codebook[3] = torch.tensor([100.0, 100.0])
        vq.ema_sum[3] = vq.ema_count[3] * vq.codebook[3]  # a code far from all data: never the nearest
    far_steps = 0
    for _ in range(60):
        out = vq(data())
        far_steps += int(vq.codebook[3].norm() > 50)
    assert 5 < far_steps < 60  # it waited while its EMA count decayed below the threshold, then moved
    assert float(vq.codebook[3].norm()) < 5.0  # into the data
    assert int(out.codes_used) == 4 and int(vq.active_codes()) == 4


def test_last_restarts_counts_the_codes_restarted_by_the_update():
    """Codes at x = 0, 10, …, 50 with EMA count 1.5, decay 0.5, threshold 1: a batch at the positions of the last
    K − k codes leaves the first k with count 0.75 < 1 (restarted), the others with 0.75 + 0.5·n ≥ 1."""
    for k in (0, 2, 3):
        vq = EMAQuantizer(VQConfig(n_codes=6, dim=2, decay=0.5, dead_threshold=1.0)).train()
        with torch.no_grad():
            vq.codebook.copy_(torch.stack([torch.arange(6.0) * 10, torch.zeros(6)], -1))
            vq.ema_count.fill_(1.5)
            vq.ema_sum.copy_(vq.codebook * 1.5)
            vq.initialized.fill_(True)
        z = vq.codebook[torch.arange(k, 6).repeat(8)].clone()  # (8·(6 − k), 2): 8 per live code
        vq(z)
        assert int(vq.last_restarts) == k, (k, int(vq.last_restarts))
        assert int(vq.active_codes()) == 6  # why active_codes cannot show restarts
    assert "last_restarts" not in vq.state_dict()  # a statistic: checkpoints keep their keys


def test_masked_modality_leaves_logits_independent_of_its_input():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    prior = tiny_prior().eval()
    b = 4
    prop, ctx = torch.randn(b, 5, 12, generator=g), random_context(b, g)
    avail = torch.ones(b, len(SCHEMA.names), dtype=torch.bool)
    for name in SCHEMA.names:
        i = SCHEMA.index(name)
        masked = avail.clone()
        masked[:, i] = False
        other = dict(ctx, **{name: 100 * torch.randn(b, *SCHEMA.shape(name), generator=g)})
        base = prior(prop, ctx, masked)
        torch.testing.assert_close(prior(prop, other, masked), base, atol=1e-6, rtol=0)
        nan = dict(ctx, **{name: torch.full_like(ctx[name], torch.nan)})
        torch.testing.assert_close(prior(prop, nan, masked), base, atol=1e-6, rtol=0)
        omitted = {k: v for k, v in ctx.items() if k != name}
        torch.testing.assert_close(prior(prop, omitted, avail), base, atol=1e-6, rtol=0)
        assert not torch.allclose(prior(prop, other, avail), prior(prop, ctx, avail), atol=1e-3)  # it is used


def test_absent_tokens_are_masked_in_attention():
    prior = tiny_prior().eval()
    seen = []

    def hook(_module, args, kwargs):
        seen.append(kwargs["key_padding_mask"].clone())

    handles = [layer.self_attn.register_forward_pre_hook(hook, with_kwargs=True) for layer in prior.transformer.layers]
    g = torch.Generator().manual_seed(0)
    avail = torch.tensor([[1, 0, 1, 0, 1, 1], [0, 0, 0, 0, 0, 0]], dtype=torch.bool)
    prior(torch.randn(2, 5, 12, generator=g), random_context(2, g), avail)
    for h in handles:
        h.remove()
    want = torch.cat((torch.zeros(2, 1 + 5, dtype=torch.bool), ~avail), 1)  # readout + 5 frames always attended
    assert len(seen) == 2 and all(torch.equal(m.bool() if m.dtype == torch.bool else m != 0, want) for m in seen)


def test_modality_dropout_rate_and_support():
    g = torch.Generator().manual_seed(0)
    avail = torch.rand(20000, 5, generator=g) < 0.6
    kept = modality_dropout(avail, 0.3, generator=g)
    assert not (kept & ~avail).any()  # never switches an absent modality on
    rate = 1 - kept[avail].float().mean()
    assert abs(float(rate) - 0.3) < 0.02
    prior = tiny_prior().train()
    prop, ctx = torch.randn(6, 5, 12, generator=g), random_context(6, g)
    full = torch.ones(6, len(SCHEMA.names), dtype=torch.bool)
    torch.manual_seed(1)
    a = prior(prop, ctx, full)
    torch.manual_seed(2)
    assert not torch.allclose(a, prior(prop, ctx, full))  # training mode drops modalities
    torch.testing.assert_close(prior(prop, ctx, full, drop=False), prior.eval()(prop, ctx, full))


def test_cfg_combines_unconditional_and_single_modality_logits():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    prior = tiny_prior().eval()
    b = 3
    prop, ctx = torch.randn(b, 5, 12, generator=g), random_context(b, g)
    avail = torch.tensor([[1, 1, 0, 1, 0, 0], [0, 0, 0, 0, 0, 0], [1, 0, 1, 0, 1, 1]], dtype=torch.bool)
    none = torch.zeros_like(avail)
    uncond = prior(prop, ctx, none)
    w = {"height": 1.5, "human_goal": 0.5, "object_goal": 1.0, "prox": 2.0}
    want = uncond.clone()
    for name, wm in w.items():
        only = none.clone()
        only[:, SCHEMA.index(name)] = avail[:, SCHEMA.index(name)]
        want += wm * avail[:, SCHEMA.index(name) : SCHEMA.index(name) + 1] * (prior(prop, ctx, only) - uncond)
    torch.testing.assert_close(guided_logits(prior, prop, ctx, avail, w), want, atol=1e-5, rtol=0)
    torch.testing.assert_close(guided_logits(prior, prop, ctx, avail, 0.0), uncond, atol=1e-5, rtol=0)
    torch.testing.assert_close(guided_logits(prior, prop, ctx, none, 3.0), uncond, atol=1e-5, rtol=0)


def test_prior_learns_codes_from_context():
    torch.manual_seed(0)
    prior = tiny_prior(n_codes=8)
    g = torch.Generator().manual_seed(0)
    b = 32
    prop, ctx = torch.randn(b, 5, 12, generator=g), random_context(b, g)
    codes = (ctx["human_goal"][:, 0] > 0).long() + 2 * (ctx["height"][:, 0, 0] > 0).long()  # a function of context
    avail = torch.ones(b, len(SCHEMA.names), dtype=torch.bool)
    opt = torch.optim.AdamW(prior.parameters(), lr=3e-3)
    for _ in range(40):
        loss = prior.loss(prop, ctx, avail, codes)
        opt.zero_grad()
        loss.backward()
        opt.step()
    prior.eval()
    assert float((prior(prop, ctx, avail).argmax(-1) == codes).float().mean()) > 0.95


def test_vq_reconstruction_loss_falls_tenfold_on_a_fixed_batch():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    b, obs_dim, prop_dim = 128, 48, 16
    obs = torch.randn(b, obs_dim, generator=g)
    obs[:, :prop_dim] = torch.randn(4, prop_dim, generator=g).repeat(b // 4, 1)  # 4 robot states, 32 refs each:
    prop = obs[:, :prop_dim]  # s^prop alone cannot tell the samples apart, the skill code has to
    teacher = torch.nn.Sequential(torch.nn.Linear(obs_dim, 64), torch.nn.ELU(), torch.nn.Linear(64, 29))
    with torch.no_grad():  # a random teacher: tanh actions of the whole observation
        action = torch.tanh(2.0 * teacher(obs))
    cfg = StudentConfig(obs_dim, prop_dim, encoder_hidden=(128, 128), decoder_hidden=(128, 128), vq=VQConfig(128, 16))
    student = VQStudent(cfg).train()
    opt = torch.optim.AdamW(student.parameters(), lr=2e-3)
    first = None
    for _ in range(150):
        loss, stats = student.loss(obs, prop, action)
        first = float(stats["bc"]) if first is None else first
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(student.parameters(), 1.0)
        opt.step()
    student.eval()
    bc = float(student.loss(obs, prop, action)[1]["bc"])
    assert bc < first / 10, (first, bc)
    torch.testing.assert_close(student.decode(prop, student.codes(obs)), student(obs, prop)[0])


def test_student_and_prior_round_trip_through_state_dict():
    cfg = StudentConfig(obs_dim=10, prop_dim=6, encoder_hidden=(16,), decoder_hidden=(16,), vq=VQConfig(16, 4))
    a = VQStudent(cfg).train()
    a.loss(torch.randn(32, 10), torch.randn(32, 6), torch.randn(32, 29))
    b = VQStudent(StudentConfig.from_dict(cfg.to_dict()))
    b.load_state_dict(a.state_dict())
    a.eval(), b.eval()
    obs, prop = torch.randn(8, 10), torch.randn(8, 6)
    torch.testing.assert_close(a(obs, prop)[0], b(obs, prop)[0])
    p, q = tiny_prior(), tiny_prior()
    q.load_state_dict(p.state_dict())
    assert q.schema == p.schema and "tokenizer._extra_state" in p.state_dict()
