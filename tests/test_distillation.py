"""Stage-II distillation algorithm on tiny models (CPU, seconds): buffer, teacher forcing, joint update."""

from __future__ import annotations

import torch

from chip.algorithms.distillation import (
    Distillation,
    DistillationBuffer,
    DistillationConfig,
    teacher_forcing_probability,
)
from chip.context.schema import ContextSchema
from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent
from chip.models.vq import VQConfig

SCHEMA = ContextSchema(names=("human_goal",))
OBS, PROP, HIST, ACT, N, T = 12, 6, 5, 29, 16, 8


def tiny(cfg: DistillationConfig) -> Distillation:
    torch.manual_seed(0)
    student = VQStudent(StudentConfig(OBS, PROP, ACT, (64,), (64,), VQConfig(n_codes=16, dim=8)))
    prior = InteractionPrior(
        PriorConfig(PROP, HIST, n_codes=16, d_model=32, n_layers=1, n_heads=2, d_ff=64, tokenizer_hidden=32), SCHEMA
    )
    return Distillation(student, prior, cfg)


def filled_buffer(gen: torch.Generator) -> DistillationBuffer:
    """Four skills: o^E near one of 4 centres, the teacher's action and the goal (one-hot) follow the skill."""
    buf = DistillationBuffer(T, N, OBS, HIST, PROP, {"human_goal": (10,)}, 1, ACT, "cpu")
    centres, actions = 2.0 * torch.randn(4, OBS, generator=gen), torch.rand(4, ACT, generator=gen) * 2 - 1
    for _ in range(T):
        skill = torch.randint(0, 4, (N,), generator=gen)
        obs = centres[skill] + 0.05 * torch.randn(N, OBS, generator=gen)
        prop = torch.randn(N, HIST, PROP, generator=gen)
        goal = torch.nn.functional.one_hot(skill, 10).float()
        buf.add(obs, prop, {"human_goal": goal}, torch.ones(N, 1, dtype=torch.bool), actions[skill], skill)
    return buf


def test_minibatches_cover_every_sample_once_per_epoch():
    gen = torch.Generator().manual_seed(0)
    buf = filled_buffer(gen)
    seen = torch.cat([mb["obs"] for mb in buf.minibatches(40, 2, gen)])  # 128 samples, 2 epochs
    assert seen.shape[0] == 2 * T * N
    key = lambda x: sorted(map(tuple, x.tolist()))  # noqa: E731
    assert key(seen[: T * N]) == key(buf.obs.flatten(0, 1)) == key(seen[T * N :])


def test_teacher_forcing_anneals_from_teacher_to_student():
    cfg = DistillationConfig(teacher_forcing_iterations=10)
    assert [teacher_forcing_probability(k, cfg) for k in (0, 5, 10, 20)] == [1.0, 0.5, 0.0, 0.0]
    alg = tiny(cfg)
    obs, prop, teacher = torch.randn(N, OBS), torch.randn(N, PROP), torch.full((N, ACT), 7.0)
    assert torch.equal(alg.act(obs, prop, teacher, iteration=0), teacher)
    student_only = alg.act(obs, prop, teacher, iteration=10)
    assert not (student_only == 7.0).any()
    mixed = alg.act(obs, prop, teacher, iteration=5, generator=torch.Generator().manual_seed(0))
    from_teacher = (mixed == 7.0).all(-1)
    assert 0 < int(from_teacher.sum()) < N  # per env, not all-or-nothing


def test_the_prior_never_shapes_the_student():
    """Detached targets and separate gradient clipping: the student trains the same with or without the prior."""
    students = []
    for w in (1.0, 0.0):
        alg = tiny(DistillationConfig(minibatch_size=32, num_learning_epochs=1, prior_weight=w, max_grad_norm=0.5))
        gen = torch.Generator().manual_seed(3)
        buf = filled_buffer(gen)
        for _ in range(3):
            buf.step = T
            alg.update(buf, gen)
        students.append(alg.student.state_dict())
    for k in students[0]:
        torch.testing.assert_close(students[0][k], students[1][k], rtol=0, atol=1e-6, msg=k)


def test_joint_update_lowers_both_losses_on_a_fixed_rollout():
    cfg = DistillationConfig(minibatch_size=64, num_learning_epochs=1, learning_rate=1e-3)
    alg = tiny(cfg)
    gen = torch.Generator().manual_seed(2)
    buf = filled_buffer(gen)
    first = last = None
    for _ in range(60):
        buf.step = T  # reuse the same rollout (update() clears the buffer)
        stats = alg.update(buf, gen)
        first = first or stats
        last = stats
    assert buf.step == 0
    assert last["bc"] < 0.3 * first["bc"], (first["bc"], last["bc"])
    assert last["loss_prior"] < first["loss_prior"], (first["loss_prior"], last["loss_prior"])
    assert last["prior_top1"] > first["prior_top1"]


def test_iteration_perplexity_is_the_summed_code_histogram_over_all_mini_batches():
    """``perplexity_iteration`` = exp(H) of the codes of every mini-batch sample together (hand computed): with the
    student's codes fixed by o^E (code 0 for obs[:, 0] < 0, else code 3), 2 epochs over 128 samples."""
    cfg = DistillationConfig(minibatch_size=32, num_learning_epochs=2, learning_rate=1e-3)
    alg = tiny(cfg)
    gen = torch.Generator().manual_seed(3)
    buf = filled_buffer(gen)
    first = buf.obs.flatten(0, 1)[:, 0]
    alg.student.codes = lambda obs: torch.where(obs[:, 0] < 0, 0, 3)  # known tokens
    n0 = int((first < 0).sum())
    p = torch.tensor([n0, T * N - n0], dtype=torch.float64) / (T * N)  # each sample seen once per epoch
    want = float(torch.exp(-(p * p.log()).sum()))
    stats = alg.update(buf, gen)
    assert 0 < n0 < T * N
    assert abs(stats["perplexity_iteration"] - want) < 1e-5 and stats["codes_used_iteration"] == 2.0
