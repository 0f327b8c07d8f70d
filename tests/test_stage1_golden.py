"""Stage-I values recorded before the architecture refactor (issue 8): the same seed, clips and actions must
give the same rewards, per-term contributions, observations and terminations afterwards.

Regenerate only on purpose (a deliberate behaviour change): ``CHIP_RECORD_GOLDEN=1 pytest tests/test_stage1_golden.py``.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import TrackingEnv
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import synthetic_clip

GOLDEN = Path(__file__).parent / "data" / "stage1_golden.pt"
CLIPS = [
    synthetic_clip("locomotion", 2.0, speed=0.3, yaw=0.5, name="walk"),
    synthetic_clip("box_transport", 2.0, name="box_stand"),
    synthetic_clip("scene", 2.0, speed=0.2, yaw=-0.3, name="scene_walk", scene_id="room_000"),
    synthetic_clip("box_transport", 2.0, speed=0.3, yaw=1.0, name="box_walk"),
]
STEPS = 40


def rollout() -> dict[str, torch.Tensor]:
    lib = MotionLibrary(CLIPS, "cpu", progress=False)
    # recorded on MuJoCo-Warp (the GPU path and the reference); the C MuJoCo backend is compared to it in
    # tests/test_sim_backends.py with its own tolerances
    env = TrackingEnv(TrackingEnvConfig(sim_backend="warp"), lib, num_envs=4, device="cpu", seed=3)
    env.reset_to(torch.arange(4), torch.tensor([0, 1, 2, 3]), torch.tensor([0.1, 0.3, 0.2, 0.8]))
    gen = torch.Generator().manual_seed(7)
    out: dict[str, list[torch.Tensor]] = {}
    for _ in range(STEPS):
        obs, reward, dones, extras = env.step(0.2 * torch.randn(4, 29, generator=gen))
        rec = {
            "reward": reward,
            "dones": dones.float(),
            "time_outs": extras["time_outs"].float(),
            "clip_ids": env.clip_ids.float(),
            **{f"obs/{k}": v for k, v in obs.items()},
            **{f"reason/{k}": v.float() for k, v in env.last_reasons.items()},
            **{
                f"log/{k}": torch.tensor(float(v))
                for k, v in extras["log"].items()
                if k.startswith(("Reward/", "Error/"))
            },
        }
        for k, v in rec.items():
            out.setdefault(k, []).append(v.clone())
    return {k: torch.stack(v) for k, v in out.items()}


def test_stage1_matches_values_recorded_before_the_refactor():
    got = rollout()
    if os.environ.get("CHIP_RECORD_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        torch.save(got, GOLDEN)
    want = torch.load(GOLDEN, weights_only=True)
    assert sorted(got) == sorted(want), set(got) ^ set(want)
    assert want["dones"].sum() > 0  # the recording covers resets
    for k in want:
        torch.testing.assert_close(got[k], want[k], rtol=1e-5, atol=1e-5, msg=k)
