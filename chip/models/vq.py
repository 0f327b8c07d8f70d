"""EMA vector quantiser (VQ-VAE, van den Oord et al. 2017): one codebook, nearest neighbour, straight-through.

Codebook updates (training mode only, no gradients): EMA of per-code assignment counts N_k and sums S_k with
``decay``, Laplace-smoothed counts, e_k = S_k / N_k. Initialisation: k-means++ (D² sampling) on the first
training batch, N_k := B / K. Dead-code rule: after every update, each code whose EMA count N_k is below
``dead_threshold`` (assignments per update) is moved to a random encoder output z of the current batch, with
N_k := threshold and S_k := threshold · z; a restarted code that then wins nothing is moved again next update.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class VQConfig:
    n_codes: int = 1024
    dim: int = 64
    decay: float = 0.99
    beta: float = 0.25  # commitment weight
    eps: float = 1e-5  # Laplace smoothing of the EMA counts
    dead_threshold: float = 1.0  # EMA assignments per update below which a code is restarted (0: never)


@dataclass
class VQOut:
    z_q: torch.Tensor  # (B, D) straight-through: forward = e_q, gradient = identity to z
    codes: torch.Tensor  # (B,) long
    commit_loss: torch.Tensor  # () β · mean_b ‖z − sg[e_q]‖²
    perplexity: torch.Tensor  # () exp(entropy) of this batch's code histogram
    codes_used: torch.Tensor  # () distinct codes in this batch


def kmeans_pp(x: torch.Tensor, k: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """k rows of x (B, D) by D² sampling (uniform once every row has been picked)."""
    idx = [int(torch.randint(x.shape[0], (1,), generator=generator))]
    d2 = (x - x[idx[0]]).square().sum(-1)
    for _ in range(k - 1):
        p = d2 if float(d2.sum()) > 0 else torch.ones_like(d2)
        idx.append(int(torch.multinomial(p, 1, generator=generator)))
        d2 = torch.minimum(d2, (x - x[idx[-1]]).square().sum(-1))
    return x[idx].clone()


class EMAQuantizer(nn.Module):
    def __init__(self, cfg: VQConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or VQConfig()
        k, d = cfg.n_codes, cfg.dim
        self.register_buffer("codebook", torch.randn(k, d))  # (K, D)
        self.register_buffer("ema_count", torch.ones(k))  # (K,)
        self.register_buffer("ema_sum", self.codebook.clone())  # (K, D)
        self.register_buffer("initialized", torch.tensor(False))
        # () codes restarted by the last update (not saved: a statistic, not state)
        self.register_buffer("last_restarts", torch.zeros((), dtype=torch.long), persistent=False)
        self._known_initialized = False  # host-side mirror: read the buffer (a device sync) until it is True

    def _load_from_state_dict(self, *args, **kwargs):
        self._known_initialized = False
        super()._load_from_state_dict(*args, **kwargs)

    def nearest(self, z: torch.Tensor) -> torch.Tensor:
        """Index (B,) of the nearest code to each z (B, D)."""
        d2 = self.codebook.square().sum(-1) - 2 * z @ self.codebook.T  # (B, K), ‖z‖² dropped
        return d2.argmin(-1)

    def lookup(self, codes: torch.Tensor) -> torch.Tensor:
        """Code vectors (..., D) of indices (...)."""
        return self.codebook[codes]

    def forward(self, z: torch.Tensor) -> VQOut:
        if self.training and not self._known_initialized:
            if not bool(self.initialized):
                self._init(z.detach())
            self._known_initialized = True
        codes = self.nearest(z.detach())
        z_q = self.codebook[codes]  # the pre-update codebook
        counts = torch.bincount(codes, minlength=self.cfg.n_codes).to(z.dtype)  # (K,)
        if self.training:
            self._update(z.detach(), codes, counts)
        commit = self.cfg.beta * (z - z_q).square().sum(-1).mean()  # z_q carries no gradient (buffer)
        p = counts / counts.sum()
        ppl = torch.exp(-(p * torch.log(p.clamp(min=1e-12))).sum())
        return VQOut(z + (z_q - z).detach(), codes, commit, ppl, (counts > 0).sum())

    @torch.no_grad()
    def _init(self, z: torch.Tensor) -> None:
        self.codebook.copy_(kmeans_pp(z, self.cfg.n_codes))
        self.ema_count.fill_(z.shape[0] / self.cfg.n_codes)  # uniform use: the grace period before a restart
        self.ema_sum.copy_(self.codebook * self.ema_count.unsqueeze(-1))
        self.initialized.fill_(True)

    @torch.no_grad()
    def _update(self, z: torch.Tensor, codes: torch.Tensor, counts: torch.Tensor) -> None:
        c = self.cfg
        self.ema_count.mul_(c.decay).add_(counts, alpha=1 - c.decay)
        self.ema_sum.mul_(c.decay).add_(torch.zeros_like(self.ema_sum).index_add_(0, codes, z), alpha=1 - c.decay)
        n = self.ema_count.sum()
        smoothed = (self.ema_count + c.eps) / (n + c.n_codes * c.eps) * n  # (K,)
        self.codebook.copy_(self.ema_sum / smoothed.unsqueeze(-1))
        dead = (self.ema_count < c.dead_threshold).unsqueeze(-1)  # (K, 1); branch-free, no host sync
        fresh = z[torch.randint(z.shape[0], (c.n_codes,), device=z.device)]  # (K, D)
        self.codebook.copy_(torch.where(dead, fresh, self.codebook))
        self.ema_sum.copy_(torch.where(dead, c.dead_threshold * fresh, self.ema_sum))
        self.ema_count.masked_fill_(dead.squeeze(-1), c.dead_threshold)
        self.last_restarts.copy_(dead.sum())

    def active_codes(self) -> torch.Tensor:
        """() codes whose EMA count is at or above the dead threshold. After an update this is always K (a
        restarted code gets its count set to the threshold): count restarts with ``last_restarts``."""
        return (self.ema_count >= self.cfg.dead_threshold).sum()
