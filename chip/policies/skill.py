"""The Stage-II policies, rebuilt from a Stage-II checkpoint alone (no env):

``StudentPolicy``  the reference-conditioned VQ-VAE student: o^E → E_η → nearest code → D_ψ(s^prop, z̃) → PD targets.
The prior acting without a reference (p_θ logits → a sampled code → D_ψ) is ``chip.policies.skill_token.
SkillTokenPolicy`` with the prior as its head (``SkillTokenPolicy.from_checkpoint`` of a Stage-II checkpoint);
``sample_tokens`` and ``decode_current`` here are its building blocks.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

from chip.context import BPS, ContextSchema
from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent
from chip.policies.policy import ACTOR_GROUPS
from chip.utils.checkpoint import CheckpointError, load_checkpoint
from chip.utils.kinds import STAGE2_KIND

MODEL_FIELDS = (
    "student_state_dict",
    "prior_state_dict",
    "bps_state_dict",
    "context_schema",
    "student_config",
    "prior_config",
)


def load_stage2_models(ckpt: dict, device: str) -> tuple[VQStudent, InteractionPrior, BPS, ContextSchema]:
    """Student, prior (eval mode), BPS point set and context schema of a loaded Stage-II checkpoint dict."""
    missing = [k for k in MODEL_FIELDS if k not in ckpt]
    if missing:
        raise CheckpointError(f"Stage-II checkpoint lacks fields {missing}; it has {sorted(ckpt)}")
    schema = ContextSchema.from_dict(ckpt["context_schema"])
    student = VQStudent(StudentConfig.from_dict(ckpt["student_config"])).to(device)
    prior = InteractionPrior(PriorConfig(**ckpt["prior_config"]), schema).to(device)
    try:
        student.load_state_dict(ckpt["student_state_dict"])
        prior.load_state_dict(ckpt["prior_state_dict"])
    except RuntimeError as e:
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]  # torch: a header, then one per key
        raise CheckpointError(
            f"Stage-II weights do not fit the models their configs describe "
            f"({lines[1 if len(lines) > 1 else 0]}{f' and {len(lines) - 2} more' if len(lines) > 2 else ''})"
        ) from e
    codes = int(student.quantizer.codebook.shape[0])  # each config matches its weights; they must match each other
    if prior.cfg.n_codes != codes or student.cfg.n_codes != codes:
        raise CheckpointError(
            f"Stage-II checkpoint: prior_config n_codes={prior.cfg.n_codes} and student_config "
            f"n_codes={student.cfg.n_codes}, but the student's codebook has {codes} codes; the "
            "prior would emit codes the decoder does not have"
        )
    if prior.cfg.prop_dim != student.cfg.prop_dim:
        raise CheckpointError(
            f"Stage-II checkpoint: prior_config prop_dim={prior.cfg.prop_dim} but student_config "
            f"prop_dim={student.cfg.prop_dim}; the two were not trained together"
        )
    bps = BPS(n_points=schema.dim("bps")).to(device)
    bps.load_state_dict(ckpt["bps_state_dict"])
    return student.eval(), prior.eval(), bps, schema


TRAINED_FIELDS = ("trained_modalities", "trained_objects")  # what Stage II fed the prior (chip.stages.stage2)


def trained_record(ckpt: dict, source: str = "checkpoint") -> tuple[dict[str, int], dict[str, int]]:
    """(``trained_modalities`` {modality: samples}, ``trained_objects`` {object category: samples}) of a Stage-II
    or Stage-III checkpoint dict; one written before these fields is refused (``CheckpointError``, one line)."""
    if any(f not in ckpt for f in TRAINED_FIELDS):
        raise CheckpointError(
            f"{source}: the Stage-II checkpoint predates the field 'trained_modalities' (what the "
            "prior trained on); distil it again with train.py stage=2"
        )
    return dict(ckpt["trained_modalities"]), dict(ckpt["trained_objects"])


def untrained_modalities(ckpt: dict, schema: ContextSchema, source: str = "checkpoint") -> tuple[str, ...]:
    """The modalities of ``schema`` that no Stage-II sample carried (count 0 or absent from the record)."""
    trained = trained_record(ckpt, source)[0]
    return tuple(m for m in schema.names if int(trained.get(m, 0)) <= 0)


def sample_tokens(logits: torch.Tensor, temperature: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """Tokens (N,) of code logits (N, K): a sample of softmax(logits / temperature); ``temperature`` <= 0 = argmax."""
    if temperature <= 0:
        return logits.argmax(-1)
    return torch.multinomial(torch.softmax(logits / temperature, -1), 1, generator=generator)[:, 0]


def decode_current(student: VQStudent, prop_hist: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
    """Actions (N, A) = D_ψ(s^prop_t, e_q) of tokens (N,); s^prop_t = the *current* frame, the newest (last) of the
    history (N, H, P) the token head read. The decoder is frozen: no gradient."""
    with torch.no_grad():
        return student.decode(prop_hist[:, -1], tokens)


def student_input(obs: TensorDict) -> torch.Tensor:
    """o^E (N, O): the Stage-I actor input, proprio ‖ reference ‖ object."""
    return torch.cat([obs[g] for g in ACTOR_GROUPS], -1)


class StudentPolicy:
    """``act(obs)``: the student's PD-target actions (N, 29) from the tracking env's observation groups."""

    obs_groups = ACTOR_GROUPS

    def __init__(self, student: VQStudent) -> None:
        self.student = student.eval()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu") -> StudentPolicy:
        student, _, _, _ = load_stage2_models(load_checkpoint(path, STAGE2_KIND, map_location=device), device)
        return cls(student)

    @torch.inference_mode()
    def act(self, obs: TensorDict, deterministic: bool = True) -> torch.Tensor:
        return self.student(student_input(obs), obs["proprio"])[0]  # the decoder is deterministic (MSE head)

    __call__ = act

    def reset(self, dones: torch.Tensor | None = None) -> None:
        """No recurrent state."""
