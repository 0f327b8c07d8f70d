"""Stage-II distillation (paper Sec. 3.4): DAgger from the Stage-I experts into the VQ-VAE student and the prior.

Readable top to bottom, as rsl-rl's algorithms: the rollout buffer, the action the env executes (teacher
forcing annealed into the student), then ``update`` — per mini-batch one AdamW step on

    L = L_VQ(student; teacher actions) + w_prior · CE(prior(s^prop_{t-4:t}, context, δ), sg[Q(E(o^E_t))])

Choices where the paper is silent (docs/stage2.md): one joint phase, the prior's targets are the *current*
student's tokens, detached, so the prior never shapes the codebook; teacher forcing: each env executes the
teacher's action with probability β_k = max(0, 1 − k / K_tf) at iteration k, else the student's (per env and
step), and every state is labelled by the teacher either way.

What the prior trained on is counted from the δ it is fed: ``trained_modalities`` (M,) samples with δ_m = 1,
``trained_categories`` (C,) samples per clip category with δ_bps or δ_prox = 1 (its object seen); Stage II saves
them, Stage III masks or refuses what stayed at 0.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch
from torch import nn

from chip.motion.categories import CATEGORIES
from chip.policies.skill import student_input
from chip.policies.skill_token import token_head_inputs

OBJECT_MODALITIES = ("bps", "prox")  # the object's shape inputs: a sample with one of them has seen its object


@dataclass
class DaggerSchedule:
    """Supplement, Stage II: horizon 32, mini-batch 8192, 3 mini-epochs, AdamW 2e-4, gradient clip 1.0,
    teacher forcing (``teacher_forcing_probability``); Stage II's and the MaskedMimic-style baseline's."""

    num_steps_per_env: int = 32
    minibatch_size: int = 8192
    num_learning_epochs: int = 3
    learning_rate: float = 2.0e-4
    weight_decay: float = 1.0e-6
    max_grad_norm: float = 1.0
    teacher_forcing_iterations: int = 100  # K_tf: β falls linearly from 1 to 0 over these iterations


@dataclass
class DistillationConfig(DaggerSchedule):
    """Stage II: the DAgger schedule and the prior's weight in the loss."""

    prior_weight: float = 1.0


class DistillationBuffer:
    """Fixed (T, N, ...) tensors of one rollout: student input o^E, s^prop history, context, δ, teacher action,
    and each sample's clip category (``chip.motion.categories`` id)."""

    def __init__(
        self,
        horizon: int,
        num_envs: int,
        obs_dim: int,
        history: int,
        prop_dim: int,
        context_shapes: dict[str, tuple[int, ...]],
        num_modalities: int,
        action_dim: int,
        device: str,
    ) -> None:
        t, n, f = horizon, num_envs, dict(device=device)
        self.obs = torch.zeros(t, n, obs_dim, **f)
        self.prop_hist = torch.zeros(t, n, history, prop_dim, **f)  # oldest first; the last frame is s_t
        self.context = {k: torch.zeros(t, n, *s, **f) for k, s in context_shapes.items()}
        self.avail = torch.zeros(t, n, num_modalities, dtype=torch.bool, **f)
        self.teacher_action = torch.zeros(t, n, action_dim, **f)
        self.category = torch.zeros(t, n, dtype=torch.long, **f)
        self.horizon, self.step = horizon, 0

    def add(self, obs, prop_hist, context: dict[str, torch.Tensor], avail, teacher_action, category) -> None:
        if self.step >= self.horizon:
            raise RuntimeError(f"DistillationBuffer is full ({self.horizon} steps); call clear() after update()")
        i = self.step
        self.obs[i].copy_(obs)
        self.prop_hist[i].copy_(prop_hist)
        for k, v in self.context.items():
            v[i].copy_(context[k])
        self.avail[i].copy_(avail)
        self.teacher_action[i].copy_(teacher_action)
        self.category[i].copy_(category)
        self.step += 1

    def clear(self) -> None:
        self.step = 0

    def minibatches(self, minibatch_size: int, epochs: int, generator: torch.Generator | None = None) -> Iterator[dict]:
        """Shuffled mini-batches over the filled steps; every sample exactly once per epoch."""
        flat = lambda x: x[: self.step].flatten(0, 1)  # noqa: E731
        data = {
            "obs": flat(self.obs),
            "prop_hist": flat(self.prop_hist),
            "avail": flat(self.avail),
            "teacher_action": flat(self.teacher_action),
            "category": flat(self.category),
            "context": {k: flat(v) for k, v in self.context.items()},
        }
        total = data["obs"].shape[0]
        for _ in range(epochs):
            perm = torch.randperm(total, device=data["obs"].device, generator=generator)
            for start in range(0, total, minibatch_size):
                idx = perm[start : start + minibatch_size]
                yield {
                    k: ({c: x[idx] for c, x in v.items()} if isinstance(v, dict) else v[idx]) for k, v in data.items()
                }


def teacher_forcing_probability(iteration: int, cfg: DaggerSchedule) -> float:
    """β_k = max(0, 1 − k / K_tf); K_tf = 0 means the student acts from the start."""
    if cfg.teacher_forcing_iterations <= 0:
        return 0.0
    return max(0.0, 1.0 - iteration / cfg.teacher_forcing_iterations)


def dagger_transition(obs, prior: nn.Module, teacher_action: torch.Tensor, category: torch.Tensor) -> tuple:
    """What ``DistillationBuffer.add`` keeps of the state the env is in: (o^E, s^prop history, context, δ of the
    ``prior``'s inputs, the *teacher's* action, each env's clip category): the label is the teacher's, whoever acts."""
    hist, ctx, avail = token_head_inputs(obs, prior.schema, prior.cfg.history)
    return student_input(obs), hist, ctx, avail, teacher_action, category


class Distillation:
    """Student (``chip.models.student.VQStudent``) and prior (``chip.models.prior.InteractionPrior``) trained
    jointly."""

    def __init__(self, student: nn.Module, prior: nn.Module, cfg: DistillationConfig) -> None:
        self.student, self.prior, self.cfg = student, prior, cfg
        params = list(student.parameters()) + list(prior.parameters())
        self.optimizer = torch.optim.AdamW(params, lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        names = prior.schema.names
        self.trained_modalities = torch.zeros(len(names), dtype=torch.long)  # (M,) samples fed with δ_m = 1
        self.trained_categories = torch.zeros(len(CATEGORIES), dtype=torch.long)  # (C,) samples with δ_bps|δ_prox
        self._object_index = [names.index(m) for m in OBJECT_MODALITIES if m in names]
        self.storage, self.teacher, self.transition = None, None, None  # ``init_storage``

    def init_storage(
        self, storage: DistillationBuffer, teacher: Callable[[dict], tuple[torch.Tensor, torch.Tensor]]
    ) -> None:
        """The rollout buffer that ``act`` + ``process_env_step`` fill and ``update`` reads; ``teacher(obs)``:
        (the teacher's action (N, A), each env's clip category (N,)) for the state the env is in."""
        self.storage, self.teacher = storage, teacher

    @torch.no_grad()
    def act(
        self,
        obs,
        prop: torch.Tensor | None = None,
        teacher_action: torch.Tensor | None = None,
        iteration: int = 0,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """The action (N, A) the env executes: the teacher's with probability β_k per env, else the student's.

        ``obs`` the env's observation groups (a TensorDict): one DAgger step of the rollout; the teacher
        (``init_storage``)
        labels the state and its ``dagger_transition`` is kept for ``process_env_step``. ``obs`` a tensor: o^E,
        with ``prop`` and ``teacher_action`` given."""
        if not isinstance(obs, torch.Tensor):  # the env's observation groups
            self.transition = dagger_transition(obs, self.prior, *self.teacher(obs))
            obs, prop, teacher_action = self.transition[0], obs["proprio"], self.transition[4]
        beta = teacher_forcing_probability(iteration, self.cfg)
        if beta >= 1.0:
            return teacher_action
        was_training = self.student.training
        self.student.eval()
        student_action, _ = self.student(obs, prop)
        self.student.train(was_training)
        use_teacher = torch.rand(obs.shape[0], 1, device=obs.device, generator=generator) < beta
        return torch.where(use_teacher, teacher_action, student_action)

    def process_env_step(self, *_) -> None:
        """After the env executed ``act``'s action: the labelled state goes into the storage."""
        self.storage.add(*self.transition)
        self.transition = None

    def update(
        self, buffer: DistillationBuffer | None = None, generator: torch.Generator | None = None
    ) -> dict[str, float]:
        """Mini-epochs over the buffer; returns mean losses and codebook / prior statistics (means over the
        mini-batches), plus ``perplexity_iteration`` / ``codes_used_iteration`` of the code histogram summed over
        all of the iteration's mini-batches (not bounded by the mini-batch size as the per-batch means are). Adds the
        δ the prior was fed to ``trained_modalities`` / ``trained_categories`` (each sample once, not per epoch)."""
        buffer = self.storage if buffer is None else buffer
        self.student.train()
        self.prior.train()
        sums: dict[str, torch.Tensor] = {}  # on the device: one host sync per update, not per mini-batch
        counts: torch.Tensor | None = None  # (K,) codes of every mini-batch sample
        seen_m = seen_c = 0  # (M,), (C,) samples fed with δ_m = 1 / with their object, summed over the epochs
        n = 0
        for mb in buffer.minibatches(self.cfg.minibatch_size, self.cfg.num_learning_epochs, generator):
            prop = mb["prop_hist"][:, -1]
            vq_loss, stats = self.student.loss(mb["obs"], prop, mb["teacher_action"])
            codes = self.student.codes(mb["obs"])  # (B,) detached targets
            batch_counts = torch.bincount(codes, minlength=self.prior.cfg.n_codes).float()
            counts = batch_counts if counts is None else counts + batch_counts
            avail = mb["avail"]  # (B, M) the δ the prior reads (its own modality dropout comes on top)
            logits = self.prior(mb["prop_hist"], mb["context"], avail)
            seen_m = seen_m + avail.sum(0)
            has_object = avail[:, self._object_index].any(-1)  # (B,) False without bps/prox in the schema
            seen_c = seen_c + torch.bincount(mb["category"][has_object], minlength=len(CATEGORIES))
            prior_loss = nn.functional.cross_entropy(logits, codes)
            loss = vq_loss + self.cfg.prior_weight * prior_loss
            self.optimizer.zero_grad()
            loss.backward()
            # clipped separately: a joint norm would let the prior's gradients scale the student's step
            nn.utils.clip_grad_norm_(self.student.parameters(), self.cfg.max_grad_norm)
            nn.utils.clip_grad_norm_(self.prior.parameters(), self.cfg.max_grad_norm)
            self.optimizer.step()
            top1 = (logits.argmax(-1) == codes).float().mean()
            values = {"loss_vq": vq_loss, "loss_prior": prior_loss, "prior_top1": top1, **stats}
            for k, v in values.items():
                v = torch.as_tensor(v, device=loss.device).detach().float()
                sums[k] = sums[k] + v if k in sums else v
            n += 1
        buffer.clear()
        if not sums:
            return {}
        epochs = self.cfg.num_learning_epochs  # every sample is in exactly one mini-batch per epoch
        self.trained_modalities += (seen_m // epochs).cpu()
        self.trained_categories += (seen_c // epochs).cpu()
        p = counts / counts.sum()  # (K,)
        entropy = -(p * torch.log(p.clamp(min=1e-30))).sum()  # 0 · log 0 = 0
        names = [*sums, "perplexity_iteration", "codes_used_iteration"]
        values = torch.cat(
            (torch.stack(list(sums.values())) / n, torch.stack((entropy.exp(), (counts > 0).sum().float())))
        )
        return dict(zip(names, values.tolist(), strict=True))
