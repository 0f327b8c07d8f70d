"""Guards against wiring errors in Stages II and III (issue 19, section 2), each against a hand computation:
the KL direction inside the Stage-III loss, the history frame the decoder reads, the DAgger label.
(The Stage-II object goal at the clip end: tests/test_context_semantics.py.)"""

from __future__ import annotations

from types import SimpleNamespace

import torch
import torch.nn.functional as F
from test_stage3_post_training import B, inputs, make_alg

from chip.models.student import StudentConfig, VQStudent
from chip.models.vq import VQConfig


def test_stage3_loss_uses_kl_policy_to_reference():
    """kl_prior of ``PostTraining.loss`` = Σ_k π_k (log π_k − log p_k), π = the policy's softmax, not KL(p ‖ π)."""
    alg = make_alg(kl_coef=1.0)
    hist, ctx, avail = inputs(3)
    g = torch.Generator().manual_seed(5)
    logits = alg.token_head(hist, ctx, avail, drop=False).detach()
    ref = F.log_softmax(3.0 * torch.randn(B, logits.shape[-1], generator=g), -1)  # far from π: asymmetric KL
    tokens = torch.zeros(B, dtype=torch.long)
    zeros = torch.zeros(B)
    critic = {"privileged": torch.zeros(B, 5), "goal": torch.zeros(B, 10)}
    _, parts = alg.loss(hist, ctx, avail, critic, tokens, F.log_softmax(logits, -1)[:, 0], zeros, zeros, zeros, ref)
    pi = torch.softmax(logits, -1)
    forward = (pi * (pi.log() - ref)).sum(-1).mean()  # KL(π ‖ p_cfg), the paper's L_KL
    backward = (ref.exp() * (ref - pi.log())).sum(-1).mean()
    assert abs(float(forward - backward)) > 0.1  # the test can tell the directions apart
    torch.testing.assert_close(parts["kl_prior"], forward, atol=1e-5, rtol=0)


def test_stage3_decodes_from_the_current_frame():
    """``SkillTokenPolicy.act`` (what Stage III trains through and eval runs) decodes with the newest frame of the
    ``proprio_history`` group: D_ψ(s^prop_t, e_q) by hand, with the token the head's argmax picks."""
    from chip.context import ContextSchema
    from chip.context.packing import context_width
    from chip.models.prior import InteractionPrior, PriorConfig
    from chip.policies.skill_token import SkillTokenPolicy

    torch.manual_seed(0)
    student = VQStudent(
        StudentConfig(
            obs_dim=4,
            prop_dim=3,
            encoder_hidden=(8,),
            decoder_hidden=(8,),
            vq=VQConfig(n_codes=4, dim=2),
            obs_normalization=False,
        )
    )
    schema = ContextSchema()
    head = InteractionPrior(
        PriorConfig(
            prop_dim=3,
            history=3,
            n_codes=4,
            d_model=8,
            n_layers=1,
            n_heads=2,
            d_ff=16,
            tokenizer_hidden=8,
            obs_normalization=False,
        ),
        schema,
    )
    policy = SkillTokenPolicy(head, student, schema, temperature=0.0)  # argmax: a known token
    hist = torch.stack([torch.full((2, 3), float(i)) for i in range(3)], 1)  # (N=2, H=3, P=3): frame i = i
    obs = {"proprio_history": hist.flatten(1), "context": torch.zeros(2, context_width(schema))}
    ctx, avail = (
        {n: torch.zeros(2, *schema.shape(n)) for n in schema.names},
        torch.zeros(2, len(schema.names), dtype=torch.bool),
    )
    tokens = head(hist, ctx, avail, drop=False).argmax(-1)
    want = student.decoder(torch.cat((torch.full((2, 3), 2.0), student.quantizer.codebook[tokens]), -1))
    torch.testing.assert_close(policy.act(obs), want)  # the newest frame (value 2)


class _Recorder:
    """Stand-ins of one Stage-II step: teacher = +1 everywhere, student = −1, the env records what it executes."""

    def __init__(self, n: int = 4, a: int = 29) -> None:
        self.n, self.a, self.executed = n, a, None
        self.lib = SimpleNamespace(clip_category=torch.zeros(n, dtype=torch.long))
        self.clip_ids = torch.arange(n)

    def obs(self):
        from tensordict import TensorDict

        return TensorDict(
            {
                "proprio": torch.zeros(self.n, 3),
                "reference": torch.zeros(self.n, 2),
                "object": torch.zeros(self.n, 1),
                "proprio_history": torch.zeros(self.n, 2 * 3),
                "context": torch.zeros(self.n, 0),
            },
            batch_size=[self.n],
        )

    def step(self, action):
        self.executed = action
        return self.obs(), None, torch.zeros(self.n, dtype=torch.bool), {}


def test_dagger_label_is_the_teachers_action_not_the_executed_one():
    from chip.algorithms.distillation import DistillationBuffer
    from chip.stages.stage2 import collect_step

    env = _Recorder()
    mixture = SimpleNamespace(
        expert_index=lambda cat: torch.zeros_like(cat), act=lambda obs, idx: torch.ones(env.n, env.a)
    )
    from chip.context import ContextSchema

    prior = SimpleNamespace(schema=ContextSchema(names=()), cfg=SimpleNamespace(history=2))  # no context modality
    alg = SimpleNamespace(
        act=lambda o_e, prop, teacher, it: -torch.ones_like(teacher), prior=prior
    )  # β = 0: the student acts
    buffer = DistillationBuffer(1, env.n, 6, 2, 3, {}, 0, env.a, "cpu")
    collect_step(env, mixture, alg, buffer, env.obs(), 7)
    assert torch.equal(env.executed, -torch.ones(env.n, env.a))  # the student's action ran
    assert torch.equal(buffer.teacher_action[0], torch.ones(env.n, env.a))  # the teacher's action is the label
