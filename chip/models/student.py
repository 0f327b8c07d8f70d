"""VQ-VAE student (paper Sec. 3.4): encoder E_η(o^E) → z ∈ R^D, EMA quantiser, decoder D_ψ(s^prop, z̃) → action.

The action is the Stage-I action u (29 normalised PD-target offsets; the env maps u to PD targets), so the
teacher's labels are used as they are. Decoder loss: squared error to the teacher's mean action, summed over
joints and averaged over the batch — the NLL of a fixed-variance Gaussian up to scale and constant; the
decoder is deterministic. L_VQ = L_bc + β · mean ‖z − sg[e_q]‖².
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, fields, replace

import torch
from rsl_rl.modules import EmpiricalNormalization
from torch import nn

from chip.models.vq import EMAQuantizer, VQConfig, VQOut


def relu_mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    layers, d = [], in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    return nn.Sequential(*layers, nn.Linear(d, out_dim))


QUANTIZER_FIELDS = {
    "n_codes": "n_codes",
    "code_dim": "dim",
    "decay": "decay",
    "beta": "beta",
    "dead_threshold": "dead_threshold",
}  # StudentConfig field: its VQConfig field
POSITIONAL = ("obs_dim", "prop_dim", "action_dim", "encoder_hidden", "decoder_hidden", "vq", "obs_normalization")


@dataclass(init=False)
class StudentConfig:
    """The student's sizes, used directly as the run config's ``student`` entry (``student.n_codes=…``): the
    quantiser's settings are flat fields (``vq`` is the ``VQConfig`` they make); the data-given sizes (0 there)
    are filled at build time with ``with_dims``. ``to_dict`` writes the checkpoint layout (settings nested under
    ``"vq"``), ``from_dict`` reads it."""

    obs_dim: int = 0  # o^E: the Stage-I actor observation (object inputs zero-padded); given by the data
    prop_dim: int = 0  # s^prop; given by the data
    action_dim: int = 29
    encoder_hidden: tuple[int, ...] = (1024, 1024, 768, 512)
    decoder_hidden: tuple[int, ...] = (1024, 1024, 768, 512)
    n_codes: int = 1024  # K codebook entries
    code_dim: int = 64  # D
    decay: float = 0.99  # EMA decay of the codebook
    beta: float = 0.25  # commitment weight
    dead_threshold: float = 1.0  # EMA assignments per update below which a code is restarted (0: never)
    obs_normalization: bool = True  # running mean/std of o^E and s^prop, updated in training mode

    def __init__(self, *args, **values) -> None:
        """Fields by name, or the leading ones by position (``POSITIONAL``, the order before the quantiser's settings
        were flat); ``vq`` (a ``VQConfig``) gives the quantiser's settings instead of their fields."""
        if len(args) > len(POSITIONAL) or set(values) & set(POSITIONAL[: len(args)]):
            raise TypeError(f"StudentConfig: at most {len(POSITIONAL)} positional fields {POSITIONAL}, each once")
        values.update(zip(POSITIONAL, args))
        vq = values.pop("vq", None)
        if vq is not None:
            if vq.eps != VQConfig.eps:
                raise ValueError(f"StudentConfig: vq.eps={vq.eps}; only the default {VQConfig.eps} is supported")
            values = {**values, **{k: getattr(vq, v) for k, v in QUANTIZER_FIELDS.items()}}
        for f in fields(self):
            default = f.default if f.default is not MISSING else f.default_factory()
            setattr(self, f.name, values.pop(f.name, default))
        if values:
            raise TypeError(
                f"StudentConfig: unknown fields {sorted(values)}; expected {[f.name for f in fields(self)]}"
            )
        self.encoder_hidden, self.decoder_hidden = tuple(self.encoder_hidden), tuple(self.decoder_hidden)

    @property
    def vq(self) -> VQConfig:
        return VQConfig(**{v: getattr(self, k) for k, v in QUANTIZER_FIELDS.items()})

    def to_dict(self) -> dict:
        """The checkpoint layout: every field, the quantiser's settings as ``"vq": VQConfig`` fields."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in QUANTIZER_FIELDS}
        return {**d, "vq": asdict(self.vq)}

    def with_dims(self, obs_dim: int, prop_dim: int) -> StudentConfig:
        """This config with the data-given sizes filled in."""
        return replace(self, obs_dim=int(obs_dim), prop_dim=int(prop_dim))

    @classmethod
    def from_dict(cls, d: dict) -> StudentConfig:
        """The config of ``to_dict``'s layout (every checkpoint's ``student_config``) or of flat fields."""
        d = dict(d)
        vq = d.pop("vq", None)
        return cls(**d, vq=VQConfig(**vq) if vq is not None else None)


class VQStudent(nn.Module):
    def __init__(self, cfg: StudentConfig):
        super().__init__()
        for name in ("obs_dim", "prop_dim"):
            if getattr(cfg, name) < 1:
                raise ValueError(
                    f"StudentConfig.{name}: expected >= 1 (given by the data: StudentConfig.with_dims), "
                    f"got {getattr(cfg, name)}"
                )
        self.cfg = cfg
        norm = EmpiricalNormalization if cfg.obs_normalization else (lambda _: nn.Identity())
        self.obs_norm, self.prop_norm = norm(cfg.obs_dim), norm(cfg.prop_dim)
        self.encoder = relu_mlp(cfg.obs_dim, cfg.encoder_hidden, cfg.vq.dim)
        self.quantizer = EMAQuantizer(cfg.vq)
        self.decoder = relu_mlp(cfg.prop_dim + cfg.vq.dim, cfg.decoder_hidden, cfg.action_dim)

    def _normalize(self, obs: torch.Tensor | None, prop: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor]:
        if self.training and self.cfg.obs_normalization:
            self.prop_norm.update(prop)
            if obs is not None:
                self.obs_norm.update(obs)
        return (None if obs is None else self.obs_norm(obs)), self.prop_norm(prop)

    def forward(self, obs: torch.Tensor, prop: torch.Tensor) -> tuple[torch.Tensor, VQOut]:
        """Reference-conditioned action (B, A) and the quantiser output, from o^E (B, O) and s^prop (B, P)."""
        obs, prop = self._normalize(obs, prop)
        vq = self.quantizer(self.encoder(obs))
        return self.decoder(torch.cat((prop, vq.z_q), -1)), vq

    def loss(self, obs, prop, teacher_action) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """L_VQ and its parts (detached): bc, commit, perplexity, codes_used."""
        action, vq = self(obs, prop)
        bc = (action - teacher_action).square().sum(-1).mean()
        stats = {
            "bc": bc.detach(),
            "commit": vq.commit_loss.detach(),
            "perplexity": vq.perplexity,
            "codes_used": vq.codes_used,
        }
        return bc + vq.commit_loss, stats

    @torch.no_grad()
    def codes(self, obs: torch.Tensor) -> torch.Tensor:
        """Teacher tokens q = Q(E(o^E)) (B,) for the prior; no normaliser or codebook update."""
        return self.quantizer.nearest(self.encoder(self.obs_norm(obs)))

    def decode(self, prop: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """Action (B, A) of skill tokens (B,) (prior acting, no reference)."""
        return self.decoder(torch.cat((self.prop_norm(prop), self.quantizer.lookup(codes)), -1))
