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
        self.lib = SimpleNamespace(
            num_clips=3,
            clip_names=["stand", "fall", "slip"],
            clip_length_s=torch.tensor([CLIPS[c][0] for c in range(3)]),
        )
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
        self.last_errors = {
            "body_pos": err[:, None].expand(n, 14),
            "body_pos_global": 2 * err[:, None].expand(n, 14),
            "anchor_pos": 0.5 * err,
        }
        self.t += 1
        return torch.zeros(n, 3), torch.zeros(n), self.last_terminated.clone(), {}


def test_success_fall_and_errors_match_a_hand_count():
    env = ScriptedEnv()
    report = evaluate_tracking(env, lambda obs: torch.zeros(obs.shape[0], 29), num_episodes=3, horizon_s=1.0)
    # clip 0: 4 steps, no termination; clip 1: falls at its 2nd step; clip 2: body_pos termination at its 1st
    eps = report["episodes"]
    assert [(e["clip"], e["success"], e["fell"], e["termination"], e["steps"]) for e in eps] == [
        ("stand", True, False, None, 4),
        ("fall", False, True, "anchor_height", 2),
        ("slip", False, False, "body_pos", 1),
    ]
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


class CountingRecorder:
    """Stands in for chip.eval.video.VideoRecorder: counts frames, records the fps it is saved at."""

    def __init__(self, sim, env_id, width, height):
        self.ok, self.frames, self.fps = True, 0, None

    def capture(self):
        self.frames += 1

    def save(self, path, fps):
        self.fps, CountingRecorder.last = fps, self
        return path


def test_video_renders_at_most_25_fps_of_simulated_time(monkeypatch, tmp_path):
    from chip.eval import tracking, video
    from chip.eval.tracking import video_frame_stride

    assert [video_frame_stride(dt) for dt in (0.02, 0.04, 0.005, 0.03, 0.25)] == [2, 1, 8, 2, 1]  # ceil(1/(25 dt))
    monkeypatch.setattr(video, "VideoRecorder", CountingRecorder)
    env = ScriptedEnv()
    env.dt, env.sim = 0.02, None  # 50 Hz control: every 2nd step rendered; clip 0 ends at the 1 s horizon = 50 steps
    env.lib.clip_length_s = torch.tensor([4.0, 4.0, 4.0])
    tracking.evaluate_tracking(
        env, lambda obs: torch.zeros(obs.shape[0], 29), 1, horizon_s=1.0, video_path=tmp_path / "v.mp4"
    )
    rec = CountingRecorder.last
    assert rec.frames == 25 and rec.fps == pytest.approx(25.0)  # the video still plays in real time
