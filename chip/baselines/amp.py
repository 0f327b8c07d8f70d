"""Adversarial motion prior (AMP, Peng et al. 2021; as TokenHSI uses it): a discriminator over short windows of
robot state tells corpus motion from the policy's, and its logit becomes a style reward.

    frame   = [h, R(q)ᵀg, R(q)ᵀv, R(q)ᵀω, q − q₀, q̇, key bodies − root (heading frame)]    (``amp_frame``, F = 83)
    window  = W consecutive frames at the control rate, oldest first                       (B, W, F)
    L_D     = BCE(D(corpus), 1) + BCE(D(policy), 0) + λ_gp E_corpus ‖∇ D‖² + λ_logit ‖w_out‖²
    r_style = −log(max(1 − sigmoid(D(policy window)), 1e-4))

Corpus and simulator frames go through the same function (``corpus_frames`` / ``sim_frames``): the corpus's
14 tracking bodies and the simulator's 30 bodies are indexed by name. Pure torch apart from the two readers.
Shapes: N envs or B windows, W frames, F features, J = 29 joints, K key bodies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from rsl_rl.modules import EmpiricalNormalization
from torch import nn

from chip.envs.history import push_frame
from chip.robot import g1
from chip.utils.rotations import quat_apply_inv, yaw_quat

KEY_BODIES = (
    "torso_link",
    "left_ankle_roll_link",
    "right_ankle_roll_link",
    "left_wrist_yaw_link",
    "right_wrist_yaw_link",
)  # in both g1.BODY_NAMES and g1.TRACKING_BODIES
FRAME_DIM = 1 + 3 + 3 + 3 + 2 * g1.NUM_JOINTS + 3 * len(KEY_BODIES)  # 83


@dataclass
class AMPConfig:
    """The discriminator and its reward (choices where TokenHSI/AMP differ or the paper is silent:
    docs/baselines.md)."""

    window: int = 4  # W frames at 50 Hz (80 ms); AMP uses 2, TokenHSI's AMP code 10 at 30 Hz
    hidden: list[int] = field(default_factory=lambda: [512, 256])
    learning_rate: float = 1.0e-4
    weight_decay: float = 1.0e-4
    grad_penalty: float = 5.0  # λ_gp on corpus windows
    logit_reg: float = 0.05  # λ_logit on the output layer's weights
    updates: int = 2  # discriminator steps per PPO iteration
    batch_size: int = 4096  # policy windows (and as many corpus windows) per step
    style_weight: float = 5.0  # r = task_weight · r_task + style_weight · Δt · r_style
    task_weight: float = 1.0
    categories: list[str] | None = None  # corpus categories the style comes from; null = all in the corpus


def amp_frame(
    root_pos: torch.Tensor,
    root_quat: torch.Tensor,
    lin_vel_w: torch.Tensor,
    ang_vel_w: torch.Tensor,
    joint_pos: torch.Tensor,
    joint_vel: torch.Tensor,
    key_pos_w: torch.Tensor,
) -> torch.Tensor:
    """(N, F) of root pose (N, 3), (N, 4) wxyz, world velocities (N, 3), joint offsets q − q₀ and velocities
    (N, J), key bodies (N, K, 3) world; heading-invariant (only h, tilt and body-frame quantities)."""
    g = torch.zeros_like(lin_vel_w)
    g[:, 2] = -1.0
    yaw = yaw_quat(root_quat)[:, None].expand(-1, key_pos_w.shape[1], -1)
    key = quat_apply_inv(yaw, key_pos_w - root_pos[:, None]).flatten(1)  # (N, 3K)
    return torch.cat(
        (
            root_pos[:, 2:3],
            quat_apply_inv(root_quat, g),
            quat_apply_inv(root_quat, lin_vel_w),
            quat_apply_inv(root_quat, ang_vel_w),
            joint_pos,
            joint_vel,
            key,
        ),
        -1,
    )


def body_index(names: tuple[str, ...]) -> list[int]:
    return [names.index(b) for b in KEY_BODIES]


def sim_frames(sim, default_joint_pos: torch.Tensor) -> torch.Tensor:
    """(N, F) of a simulator's current state."""
    key = sim.body_pos_w[:, body_index(g1.BODY_NAMES)]
    return amp_frame(
        sim.root_pos,
        sim.root_quat,
        sim.root_lin_vel_w,
        sim.root_ang_vel_w,
        sim.joint_pos - default_joint_pos,
        sim.joint_vel,
        key,
    )


def corpus_frames(frame, default_joint_pos: torch.Tensor) -> torch.Tensor:
    """(B, F) of a ``chip.motion.library.MotionFrame``."""
    key = frame.body_pos[:, body_index(g1.TRACKING_BODIES)]
    return amp_frame(
        frame.root_pos,
        frame.root_quat,
        frame.root_lin_vel,
        frame.root_ang_vel,
        frame.joint_pos - default_joint_pos,
        frame.joint_vel,
        key,
    )


def corpus_windows(
    lib, n: int, window: int, dt: float, default_joint_pos: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """(n, W, F) windows of the corpus ``lib`` (a ``MotionLibrary``): clips by the library's weights, start
    times uniform where the whole window fits (a clip shorter than it repeats its last frame)."""
    clips, t0 = lib.sample(n, generator)
    span = (window - 1) * dt
    t0 = torch.minimum(t0, (lib.clip_length_s[clips] - span).clamp(min=0.0))
    return torch.stack([corpus_frames(lib.query(clips, t0 + k * dt), default_joint_pos) for k in range(window)], 1)


class WindowHistory:
    """The last W AMP frames of each env, oldest first; an env whose episode restarted refills with its frame
    (``chip.envs.history.push_frame``). ``age`` (N,) counts the frames since the restart."""

    def __init__(self, first: torch.Tensor, window: int) -> None:  # first (N, F)
        self.hist = first[:, None].repeat(1, window, 1)  # (N, W, F)
        self.age = torch.ones(first.shape[0], dtype=torch.long, device=first.device)

    def push(self, frame: torch.Tensor, restarted: torch.Tensor) -> torch.Tensor:
        """Append ``frame`` (N, F); envs in ``restarted`` (N,) bool start over. Returns the windows (N, W, F)."""
        stepped = torch.ones_like(restarted)
        self.hist = push_frame(self.hist, frame, stepped, restarted)
        self.age = torch.where(restarted, 1, self.age + 1)
        return self.hist


class AMPDiscriminator(nn.Module):
    """D(window) logits (B,) of windows (B, W, F): running input normalisation → MLP (ReLU) → 1."""

    def __init__(self, window: int, frame_dim: int = FRAME_DIM, hidden: list[int] | tuple[int, ...] = (512, 256)):
        super().__init__()
        self.window, self.frame_dim = window, frame_dim
        self.norm = EmpiricalNormalization(window * frame_dim)
        layers, d = [], window * frame_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        self.trunk = nn.Sequential(*layers)
        self.out = nn.Linear(d, 1)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        return self.out(self.trunk(self.norm(windows.flatten(1))))[:, 0]

    @torch.no_grad()
    def update_normalization(self, windows: torch.Tensor) -> None:
        self.norm.train()
        self.norm.update(windows.flatten(1))
        self.norm.eval()


def discriminator_loss(
    disc: AMPDiscriminator, real: torch.Tensor, fake: torch.Tensor, grad_penalty: float, logit_reg: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_D of corpus windows ``real`` and policy windows ``fake`` (B, W, F); parts detached."""
    real = real.detach().requires_grad_(True)
    d_real, d_fake = disc(real), disc(fake.detach())
    bce = F.binary_cross_entropy_with_logits(d_real, torch.ones_like(d_real)) + F.binary_cross_entropy_with_logits(
        d_fake, torch.zeros_like(d_fake)
    )
    (grad,) = torch.autograd.grad(d_real.sum(), real, create_graph=True)
    gp = grad.flatten(1).square().sum(-1).mean()
    reg = disc.out.weight.square().sum()
    loss = bce + grad_penalty * gp + logit_reg * reg
    acc = 0.5 * ((d_real > 0).float().mean() + (d_fake < 0).float().mean())
    return loss, {
        "disc_bce": bce.detach(),
        "disc_grad_penalty": gp.detach(),
        "disc_accuracy": acc.detach(),
        "disc_real_logit": d_real.mean().detach(),
        "disc_fake_logit": d_fake.mean().detach(),
    }


@torch.no_grad()
def style_reward(disc: AMPDiscriminator, windows: torch.Tensor) -> torch.Tensor:
    """r_style (B,) = −log(max(1 − sigmoid(D), 1e-4)) of windows (B, W, F)."""
    return -torch.log((1.0 - torch.sigmoid(disc(windows))).clamp(min=1e-4))


class AMP:
    """The discriminator, its optimizer and the step: ``update(policy windows, corpus windows)``."""

    def __init__(self, cfg: AMPConfig, device: str) -> None:
        self.cfg = cfg
        self.disc = AMPDiscriminator(cfg.window, FRAME_DIM, cfg.hidden).to(device)
        self.optimizer = torch.optim.AdamW(self.disc.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)

    def update(self, fake: torch.Tensor, sample_real, generator: torch.Generator | None = None) -> dict[str, float]:
        """``cfg.updates`` steps on mini-batches of the policy windows ``fake`` (B, W, F) against as many corpus
        windows ``sample_real(n)`` (n, W, F); mean loss parts."""
        c, sums = self.cfg, {}
        for _ in range(c.updates):
            idx = torch.randint(
                fake.shape[0], (min(c.batch_size, fake.shape[0]),), device=fake.device, generator=generator
            )
            real = sample_real(idx.numel())
            self.disc.update_normalization(torch.cat((real, fake[idx])))
            loss, parts = discriminator_loss(self.disc, real, fake[idx], c.grad_penalty, c.logit_reg)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + float(v)
        return {k: v / c.updates for k, v in sums.items()}

    def state_dict(self) -> dict:
        return {"disc_state_dict": self.disc.state_dict(), "disc_optimizer_state_dict": self.optimizer.state_dict()}
