"""The AMP discriminator of the TokenHSI-style baseline (chip.baselines.amp), on the CPU: it separates corpus
windows from windows of a G1 driven by random actions after a few steps; its frame is heading-invariant; the
window history restarts with an episode."""

from __future__ import annotations

import math

import pytest
import torch

from chip.baselines.amp import AMP, FRAME_DIM, AMPConfig, WindowHistory, amp_frame, corpus_windows, sim_frames
from chip.utils.rotations import quat_from_yaw

W = 3


@pytest.fixture(scope="module")
def windows(tmp_path_factory):
    """(corpus windows, random-action windows), 64 each, of a synthetic locomotion corpus and a 4-env task env."""
    from chip.envs.tasks.config import TaskEnvConfig
    from chip.envs.tasks.env import make_task_env
    from chip.motion.library import MotionLibrary
    from chip.motion.synthetic import write_synthetic_corpus

    corpus = write_synthetic_corpus(tmp_path_factory.mktemp("corpus"), ("locomotion",), 2, 1.0)
    lib = MotionLibrary(corpus, progress=False)
    env = make_task_env("navigation", TaskEnvConfig(scenes=["room_000"], pool_points=256), 4, "cpu", 0)
    q0 = env.default_joint_pos
    gen = torch.Generator().manual_seed(0)
    hist, fake = WindowHistory(sim_frames(env.sim, q0), W), []
    for _ in range(16 + W):
        _, _, dones, _ = env.step(2 * torch.rand(4, 29, generator=gen) - 1)
        fake.append(hist.push(sim_frames(env.sim, q0), dones).clone())
    fake = torch.cat(fake[W:])  # (64, W, F): windows of 16 steps × 4 envs after the first full window
    real = corpus_windows(lib, 64, W, env.dt, q0, gen)
    return real, fake


def test_discriminator_separates_corpus_from_random_actions(windows):
    real, fake = windows
    assert real.shape == fake.shape == (64, W, FRAME_DIM)
    torch.manual_seed(0)
    amp = AMP(AMPConfig(window=W, hidden=[64, 32], learning_rate=3e-3, updates=80, batch_size=32), "cpu")
    gen = torch.Generator().manual_seed(1)
    train_real, test_real, train_fake, test_fake = real[:32], real[32:], fake[:32], fake[32:]
    pick = lambda n: train_real[torch.randint(32, (n,), generator=gen)]  # noqa: E731
    before = amp.disc(test_real).mean() - amp.disc(test_fake).mean()
    stats = amp.update(train_fake, pick, gen)
    with torch.no_grad():
        d_real, d_fake = amp.disc(test_real), amp.disc(test_fake)
    auc = (d_real[:, None] > d_fake[None, :]).float().mean()  # P(D ranks a corpus window above a random one)
    acc = 0.5 * ((d_real > 0).float().mean() + (d_fake < 0).float().mean())  # as a classifier at logit 0
    assert auc >= 0.95 and acc >= 0.9, (auc, acc, stats)  # on windows it never trained on
    assert d_real.mean() - d_fake.mean() > before + 1.0
    from chip.baselines.amp import style_reward

    assert style_reward(amp.disc, test_real).mean() > style_reward(amp.disc, test_fake).mean()


def test_frame_is_heading_invariant():
    torch.manual_seed(0)
    n = 5
    pos, lin, ang = torch.randn(n, 3), torch.randn(n, 3), torch.randn(n, 3)
    q, qd, key = torch.randn(n, 29), torch.randn(n, 29), torch.randn(n, 5, 3)
    quat = quat_from_yaw(torch.rand(n))
    turn = quat_from_yaw(torch.full((n,), math.pi / 3))
    from chip.utils.rotations import quat_apply, quat_mul

    rot = lambda v: quat_apply(turn[:, None].expand(-1, v.shape[1], -1), v) if v.dim() == 3 else quat_apply(turn, v)  # noqa: E731
    a = amp_frame(pos, quat, lin, ang, q, qd, key)
    b = amp_frame(rot(pos), quat_mul(turn, quat), rot(lin), rot(ang), q, qd, rot(key))
    assert a.shape == (n, FRAME_DIM)
    assert torch.allclose(a, b, atol=1e-5)


def test_window_history_restarts_with_the_episode():
    first = torch.zeros(2, 4)
    h = WindowHistory(first, 3)
    h.push(torch.ones(2, 4), torch.tensor([False, False]))
    out = h.push(2 * torch.ones(2, 4), torch.tensor([False, True]))
    assert out[0, :, 0].tolist() == [0.0, 1.0, 2.0]  # oldest first
    assert out[1, :, 0].tolist() == [2.0, 2.0, 2.0]  # restarted: its first frame, W times
    assert h.age.tolist() == [3, 1]
