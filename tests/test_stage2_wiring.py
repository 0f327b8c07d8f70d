"""Stage-II wiring guards (issue 30 §3), each against a hand computation or a behaviour, tiny sizes on the CPU.

- One ``Distillation.update`` step is the hand-computed gradient of
  L = ‖D(s_t, z̃) − a*‖² + β‖z − sg[e_q]‖² + w_prior · CE(p_θ(s_{t-H+1:t}, U, δ), sg[q]): every student and prior
  gradient the optimizer received (AdamW's first moment after one step is (1 − β₁)·g), the reported parts too.
- A DAgger rollout whose teacher action is decided by the *current* proprio frame alone (older frames independent
  noise, a 2-code bottleneck): through ``collect_step`` and ``update`` the student learns it and acts on it.
- The prior trains in training mode: its modality dropout thins the δ of the buffer at ``p_mask`` and its s^prop
  normaliser counts every frame, even when it arrives in eval mode (as after loading or wrapping in a policy);
  the student's codebook and normalisers update too.

The mutations each test catches: docs/stage2.md, "Wiring guards".
"""

from __future__ import annotations

import copy
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from chip.algorithms.distillation import Distillation, DistillationBuffer, DistillationConfig
from chip.context import ContextSchema
from chip.context.packing import pack_context
from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny tensors: one intra-op thread is ~5x faster than two on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


SCHEMA = ContextSchema(names=("human_goal", "object_goal", "bps"), bps=(6,))
P, H, A = 4, 3, 3  # s^prop width, history frames, action width


def student(n_codes: int = 4, beta: float = 0.4, norm: bool = False, hidden: int = 8) -> VQStudent:
    return VQStudent(
        StudentConfig(
            obs_dim=6,
            prop_dim=P,
            action_dim=A,
            encoder_hidden=(hidden,),
            decoder_hidden=(hidden,),
            n_codes=n_codes,
            code_dim=2,
            beta=beta,
            dead_threshold=0.0,
            obs_normalization=norm,
        )
    )


def prior(p_mask: float = 0.0, norm: bool = False, n_codes: int = 4) -> InteractionPrior:
    return InteractionPrior(
        PriorConfig(
            prop_dim=P,
            history=H,
            n_codes=n_codes,
            d_model=8,
            n_layers=1,
            n_heads=2,
            d_ff=16,
            tokenizer_hidden=8,
            p_mask=p_mask,
            obs_normalization=norm,
        ),
        SCHEMA,
    )


def filled_buffer(t: int, n: int, seed: int = 0) -> DistillationBuffer:
    """A buffer of random samples, every history frame distinct, δ random."""
    g = torch.Generator().manual_seed(seed)
    buf = DistillationBuffer(t, n, 6, H, P, {m: SCHEMA.shape(m) for m in SCHEMA.names}, len(SCHEMA.names), A, "cpu")
    for _ in range(t):
        ctx = {m: torch.randn(n, *SCHEMA.shape(m), generator=g) for m in SCHEMA.names}
        avail = torch.rand(n, len(SCHEMA.names), generator=g) < 0.6
        buf.add(
            torch.randn(n, 6, generator=g),
            torch.randn(n, H, P, generator=g),
            ctx,
            avail,
            torch.randn(n, A, generator=g),
            torch.zeros(n, dtype=torch.long),
        )
    return buf


def test_one_update_is_the_hand_computed_gradient_of_the_distillation_loss():
    """Hand reference on copies taken before the update: z = E(o^E), q = nearest code, decoder input
    (s^prop_t = the *newest* history frame, z + sg[e_q − z]), bc = mean Σ_j (â − a*)², commitment β mean ‖z − e_q‖²
    (β = 0.4, not the default), prior CE to the tokens q' of the current student (its encoder, the codebook after
    this batch's EMA update) with weight 0.7 (not the default). Every gradient the optimizer received must equal
    the hand one (clipping off, one mini-batch, one epoch), and the reported loss_vq / bc / commit / loss_prior."""
    torch.manual_seed(0)
    s, p = student(), prior()
    s.train()
    s(torch.randn(64, 6), torch.randn(64, P))  # the codebook initialised before the step (k-means++ is random)
    buf = filled_buffer(2, 5)
    data = {k: getattr(buf, k).flatten(0, 1).clone() for k in ("obs", "prop_hist", "avail", "teacher_action")}
    ctx = {k: v.flatten(0, 1).clone() for k, v in buf.context.items()}
    ref_s, ref_p = copy.deepcopy(s), copy.deepcopy(p)
    alg = Distillation(
        s,
        p,
        DistillationConfig(
            minibatch_size=10, num_learning_epochs=1, max_grad_norm=1e9, prior_weight=0.7, learning_rate=1e-3
        ),
    )
    stats = alg.update(buf)

    z = ref_s.encoder(data["obs"])
    book = ref_s.quantizer.codebook.clone()
    q = torch.cdist(z.detach(), book).argmin(-1)
    e_q = book[q]
    action = ref_s.decoder(torch.cat((data["prop_hist"][:, -1], z + (e_q - z).detach()), -1))
    bc = (action - data["teacher_action"]).square().sum(-1).mean()
    commit = 0.4 * (z - e_q).square().sum(-1).mean()
    targets = torch.cdist(z.detach(), s.quantizer.codebook).argmin(-1)  # the codebook after this batch's EMA update
    ce = F.cross_entropy(ref_p(data["prop_hist"], ctx, data["avail"], drop=False), targets)
    (bc + commit + 0.7 * ce).backward()

    for name, model, ref in (("student", s, ref_s), ("prior", p, ref_p)):
        for (k, param), ref_param in zip(model.named_parameters(), ref.parameters(), strict=True):
            state = alg.optimizer.state.get(param, {})
            got = state["exp_avg"] / 0.1 if "exp_avg" in state else torch.zeros_like(param)  # AdamW β₁ = 0.9
            want = ref_param.grad if ref_param.grad is not None else torch.zeros_like(param)
            torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-4, msg=f"{name}.{k}")
    assert min(float(commit.detach()), float(bc.detach()), float(ce.detach())) > 0.01  # each part matters
    for key, want in (("bc", bc), ("commit", commit), ("loss_vq", bc + commit), ("loss_prior", ce)):
        assert abs(stats[key] - float(want.detach())) < 1e-5, (key, stats[key], float(want.detach()))


class CurrentFrameEnv:
    """Stand-in tracking env: each step every env gets a fresh s^prop frame s_t ~ N(0, 1); ``proprio_history``
    holds the last H frames (older ones independent of s_t); the teacher's action is W s_t, nothing else."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.g = n, torch.Generator().manual_seed(seed)
        self.lib = SimpleNamespace(clip_category=torch.zeros(1, dtype=torch.long))
        self.clip_ids = torch.zeros(n, dtype=torch.long)
        self.hist = torch.randn(n, H, P, generator=self.g)

    def observations(self) -> TensorDict:
        s_t = self.hist[:, -1]
        ctx = {m: torch.zeros(self.n, *SCHEMA.shape(m)) for m in SCHEMA.names}
        avail = torch.zeros(self.n, len(SCHEMA.names), dtype=torch.bool)
        return TensorDict(
            {
                "proprio": s_t.clone(),
                "reference": torch.zeros(self.n, 1),
                "object": torch.zeros(self.n, 1),
                "proprio_history": self.hist.flatten(1).clone(),
                "context": pack_context(ctx, avail, SCHEMA),
            },
            batch_size=[self.n],
        )

    def step(self, action):
        self.executed = action.clone()
        self.hist = torch.cat((self.hist[:, 1:], torch.randn(self.n, 1, P, generator=self.g)), 1)
        return self.observations(), None, torch.zeros(self.n, dtype=torch.bool), {}


W = torch.tensor([[1.0, -0.5, 0.0], [0.5, 1.0, -1.0], [0.0, 0.5, 1.0], [-1.0, 0.0, 0.5]])  # (P, A)


def test_the_current_proprio_frame_decides_the_students_action():
    """DAgger through ``collect_step``: the teacher acts W s_t; o^E holds s_t too, but the 2-code bottleneck cannot
    carry it, so only a decoder reading the current frame learns it. After training, the action the env executes
    once the student acts alone (β = 0) on fresh states matches W s_t to 10 % (a decoder trained or run on an
    older frame: ~100 %)."""
    from chip.stages.stage2 import collect_step

    torch.manual_seed(0)
    s, p = student(n_codes=2, norm=True, hidden=32), prior(n_codes=2)
    o_dim = 6  # o^E = proprio (4) | reference (1) | object (1)
    alg = Distillation(
        s,
        p,
        DistillationConfig(
            minibatch_size=256, num_learning_epochs=1, learning_rate=5e-3, teacher_forcing_iterations=10
        ),
    )
    mixture = SimpleNamespace(expert_index=lambda c: torch.zeros_like(c), act=lambda obs, idx: obs["proprio"] @ W)
    env = CurrentFrameEnv(64, seed=1)
    buf = DistillationBuffer(
        4, 64, o_dim, H, P, {m: SCHEMA.shape(m) for m in SCHEMA.names}, len(SCHEMA.names), A, "cpu"
    )
    obs = env.observations()
    for it in range(100):
        for _ in range(4):
            obs = collect_step(env, mixture, alg, buf, obs, it)
        alg.update(buf)
    test = CurrentFrameEnv(512, seed=2)
    obs = test.observations()
    shapes = {m: SCHEMA.shape(m) for m in SCHEMA.names}
    collect_step(
        test, mixture, alg, DistillationBuffer(1, 512, o_dim, H, P, shapes, len(SCHEMA.names), A, "cpu"), obs, 10**6
    )  # β = 0: the env executes the student's action
    acted, want = test.executed, obs["proprio"] @ W
    rel = float((acted - want).square().sum(-1).mean() / want.square().sum(-1).mean())
    assert rel < 0.1, f"relative error {rel:.3f}: the student does not act on the current frame"


def test_the_prior_trains_in_training_mode_with_its_modality_dropout():
    """A prior handed to ``Distillation`` in eval mode (as after loading, or after a ``SkillTokenPolicy`` wrapped
    it) still trains as the paper's: the δ its tokenizer reads is the buffer's thinned at p_mask = 0.5 (never a
    modality the buffer lacks), its s^prop normaliser counts every history frame of every sample; the student's
    codebook moves by EMA and its normalisers count every sample."""
    torch.manual_seed(0)
    s, p = student(norm=True), prior(p_mask=0.5, norm=True)
    p.eval(), s.eval()
    seen = []
    p.tokenizer.register_forward_hook(lambda mod, args, out: seen.append(args[1].clone()))
    buf = filled_buffer(4, 100)
    given = buf.avail.flatten(0, 1).clone()
    alg = Distillation(s, p, DistillationConfig(minibatch_size=400, num_learning_epochs=2))
    s.train()
    s(torch.randn(64, 6), torch.randn(64, P))  # codebook initialised
    s.eval()
    book = s.quantizer.codebook.clone()
    count_p, count_s = int(p.prop_norm.count), int(s.prop_norm.count)
    alg.update(buf)
    assert len(seen) == 2 and all(a.shape == given.shape for a in seen)
    for a in seen:  # one mini-batch per epoch: the rows are a permutation of the buffer's, compare the totals
        assert bool((a.sum(0) <= given.sum(0)).all())  # per modality never more than the buffer holds
        kept = float(a.sum()) / float(given.sum())
        assert 0.4 < kept < 0.6, f"kept {kept:.2f} of the δ entries (p_mask = 0.5: ~0.5)"
    assert int(p.prop_norm.count) - count_p == 2 * 400 * H  # every frame of every sample, each epoch
    assert int(s.prop_norm.count) - count_s == 2 * 400 and not torch.equal(s.quantizer.codebook, book)


def test_the_prior_never_reads_a_modality_the_buffer_lacks():
    """Per sample: the δ the tokenizer reads is within the buffer's δ of that sample (matched by its history)."""
    torch.manual_seed(0)
    s, p = student(), prior(p_mask=0.3)
    rows = []
    p.tokenizer.register_forward_hook(lambda mod, args, out: rows.append(args[1].clone()))
    hists = []
    p.register_forward_pre_hook(lambda mod, args: hists.append(args[0].clone()))
    buf = filled_buffer(2, 50, seed=3)
    hist_all, given = buf.prop_hist.flatten(0, 1).clone(), buf.avail.flatten(0, 1).clone()
    alg = Distillation(s, p, DistillationConfig(minibatch_size=25, num_learning_epochs=1))
    alg.update(buf)
    for h, a in zip(hists, rows, strict=True):
        idx = (h[:, None] == hist_all[None]).flatten(2).all(-1).float().argmax(-1)  # the buffer row of each sample
        assert torch.equal(h, hist_all[idx])
        assert not bool((a & ~given[idx]).any()), "the prior read a modality the sample does not have"
