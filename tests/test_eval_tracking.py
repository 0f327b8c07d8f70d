"""``evaluate_tracking``'s bookkeeping (success, fall, MPJPE, anchor, terminations) on a scripted rollout."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from chip.eval.tracking import evaluate_tracking

# clip -> (length s, step index of the first termination or None, its reason); dt 0.25 s, horizon 1 s = 4 steps
CLIPS = {0: (1.0, None, None), 1: (2.0, 1, "anchor_height"), 2: (0.5, 0, "body_pos")}
DEAD = 99.0  # error reported after a termination (the env has reset that world); must never be counted


class ScriptedEnv:
    """The attributes evaluate_tracking reads; env i's body error at step t is 0.1 (t+1) + 0.01 clip."""

    num_envs, device, dt = 2, "cpu", 0.25

    def __init__(self) -> None:
        self.lib = SimpleNamespace(num_clips=3, clip_names=["stand", "fall", "slip"],
                                   clip_length_s=torch.tensor([CLIPS[c][0] for c in range(3)]))  # fmt: skip
        self.actions = []

    def reset_to(self, env_ids, clips, times):
        assert env_ids.tolist() == [0, 1] and times.eq(0).all()
        self.clips, self.t = clips.clone(), 0
        return torch.zeros(self.num_envs, 3)

    def step(self, actions):
        self.actions.append(actions)
        t, n = self.t, self.num_envs
        first = torch.tensor([CLIPS[int(c)][1] if CLIPS[int(c)][1] is not None else 10**6 for c in self.clips])
        err = torch.where(t > first, DEAD, 0.1 * (t + 1) + 0.01 * self.clips.float())  # (N,)
        self.last_terminated = t >= first  # keeps terminating after the first time, as a reset world may
        at_first = t == first
        fall = torch.tensor([CLIPS[int(c)][2] == "anchor_height" for c in self.clips]) & at_first
        self.last_reasons = {"anchor_height": fall, "body_pos": self.last_terminated & ~fall}
        self.last_errors = {"body_pos": err[:, None].expand(n, 14), "body_pos_global": 2 * err[:, None].expand(n, 14),
                            "anchor_pos": 0.5 * err}  # fmt: skip
        self.t += 1
        return torch.zeros(n, 3), torch.zeros(n), self.last_terminated.clone(), {}


def test_success_fall_and_errors_match_a_hand_count():
    env = ScriptedEnv()
    report = evaluate_tracking(env, lambda obs: torch.zeros(obs.shape[0], 29), num_episodes=3, horizon_s=1.0)
    # clip 0: 4 steps, no termination; clip 1: falls at its 2nd step; clip 2: body_pos termination at its 1st
    eps = report["episodes"]
    assert [(e["clip"], e["success"], e["fell"], e["termination"], e["steps"]) for e in eps] == [
        ("stand", True, False, None, 4), ("fall", False, True, "anchor_height", 2), ("slip", False, False, "body_pos", 1)]  # fmt: skip
    mpjpe = [(0.1 + 0.2 + 0.3 + 0.4) / 4, (0.11 + 0.21) / 2, 0.12]
    assert [e["mpjpe_m"] for e in eps] == pytest.approx(mpjpe, rel=1e-5)
    assert [e["anchor_error_m"] for e in eps] == pytest.approx([0.5 * m for m in mpjpe], rel=1e-5)
    assert report["num_episodes"] == 3 and report["success_rate"] == pytest.approx(1 / 3)
    assert report["fall_rate"] == pytest.approx(1 / 3)
    assert report["terminations"] == {"anchor_height": 1, "body_pos": 1}
    frame_mean = (0.25 * 4 + 0.16 * 2 + 0.12 * 1) / 7  # frame-weighted over the 7 evaluated steps
    assert report["mean_body_pos_error_m"] == pytest.approx(frame_mean, rel=1e-5)
    assert report["mean_body_pos_error_global_m"] == pytest.approx(2 * frame_mean, rel=1e-5)
    assert report["mean_anchor_error_m"] == pytest.approx(0.5 * frame_mean, rel=1e-5)
    assert len(env.actions) == 4 + 1  # batch 1 (clips 0, 1) runs 4 steps; batch 2 (clip 2, padded) stops after 1
