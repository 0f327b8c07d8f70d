"""Stage-I sanity baselines that need no trained policy, a test helper (figures in docs/results/stage1.md).

kinematic playback   the sim state is set to the reference at every frame: the env's tracking errors against
                     that same frame must be ~0 (FK and sim kinematics agree; frames and units right).
PD playback          the PD targets are the reference joint angles of the next frame, the root is free: how
                     long the robot follows the clip before a termination bounds what the thresholds allow
                     without any balance control (run through ``evaluate_tracking``, so the same metrics).
"""

from __future__ import annotations

import torch


@torch.inference_mode()
def kinematic_playback(env, step_s: float = 0.1) -> dict:
    """Max tracking errors over every clip of ``env.lib`` at times 0, step_s, 2 step_s, … (sim set to the frame)."""
    lib, n, dev = env.lib, env.num_envs, env.device
    clips, times = [], []
    for c in range(lib.num_clips):
        t = torch.arange(0.0, float(lib.clip_length_s[c]) - 1e-6, step_s)
        clips.append(torch.full_like(t, c, dtype=torch.long))
        times.append(t)
    clips, times = torch.cat(clips).to(dev), torch.cat(times).to(dev)
    worst: dict[str, float] = {}
    for i in range(0, clips.numel(), n):
        c, t = clips[i : i + n], times[i : i + n]
        b = c.numel()
        c = torch.cat([c, c[:1].expand(n - b)])
        t = torch.cat([t, t[:1].expand(n - b)])
        env.reset_to(torch.arange(n, device=dev), c, t)
        _, _, err, reasons = env._reward_and_terminations(env.lib.query(c, t))
        for k in ("anchor_pos", "anchor_rot", "body_pos", "body_rot", "body_lin_vel", "body_ang_vel"):
            worst[k] = max(worst.get(k, 0.0), float(err[k][:b].max()))
        worst["terminated"] = worst.get("terminated", 0.0) + float(torch.stack(list(reasons.values())).any(0)[:b].sum())
    return {"frames": int(clips.numel()), "max_error": worst}


class PDPlayback:
    """A 'policy' whose action puts the PD targets on the reference joint angles of the next frame."""

    def __init__(self, env) -> None:
        self.env = env

    def __call__(self, obs) -> torch.Tensor:
        return self.env.actions_for_targets(self.env._ref_next.joint_pos)
