"""Stage-I evaluation: roll a tracking policy over an expert's clips and report success and errors.

Each episode starts at a clip's first frame (t = 0) and runs for min(clip length, horizon) seconds.
success    the episode reached its end without early termination (kinematic or bad world)
fall       the episode ended by the anchor-height termination (pelvis > 0.25 m off the reference height)
mpjpe      mean over steps and the 14 tracked bodies of ||p̃_b* − p_b|| after the reference alignment
           (planar position + yaw of the pelvis; MPJPE-style, m); ``..._global`` without alignment
anchor     mean pelvis position error ||p_a* − p_a|| (m)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from chip.utils.checkpoint import atomic_write_text, clean_stale_tmp

VIDEO_MAX_FPS = 25.0  # software GL renders a frame in 0.3-0.6 s on 2 cores: a 50 Hz control rate is rendered at 25 fps


def video_frame_stride(control_dt: float, max_fps: float = VIDEO_MAX_FPS) -> int:
    """Render every k-th control step so the video has at most ``max_fps`` frames per second of simulated time."""
    return max(1, math.ceil(1.0 / (control_dt * max_fps) - 1e-9))


@torch.inference_mode()
def evaluate_tracking(
    env,
    policy,
    num_episodes: int,
    horizon_s: float,
    video_path: Path | None = None,
    video_size: tuple[int, int] = (640, 480),
) -> dict:
    """Metrics over ``num_episodes`` episodes (clip ``i % num_clips`` for episode i); see the module docstring."""
    from tqdm import tqdm

    if not (isinstance(horizon_s, (int, float)) and math.isfinite(horizon_s) and horizon_s > 0):
        raise ValueError(f"evaluate_tracking: field 'horizon_s': expected a finite number > 0, got {horizon_s!r}")
    if num_episodes < 1:
        raise ValueError(f"evaluate_tracking: field 'num_episodes': expected >= 1, got {num_episodes}")
    lib, n, dev = env.lib, env.num_envs, env.device
    all_clips = torch.arange(num_episodes, device=dev) % lib.num_clips
    reasons_total: dict[str, int] = {}
    per_episode = []
    recorder = None
    if video_path is not None:
        from chip.eval.video import VideoRecorder

        recorder = VideoRecorder(env.sim, 0, *video_size)
        stride = video_frame_stride(env.dt)
        if not recorder.ok:
            print(f"[video] skipped: {recorder.reason}")
    bar = tqdm(total=num_episodes, desc="evaluating", unit="episode")
    for start in range(0, num_episodes, n):
        clips = all_clips[start : start + n]
        b = clips.numel()
        clips_full = torch.cat([clips, clips[: n - b].repeat(math.ceil((n - b) / max(b, 1)))[: n - b]])
        obs = env.reset_to(torch.arange(n, device=dev), clips_full, torch.zeros(n, device=dev))
        length = torch.minimum(lib.clip_length_s[clips_full], torch.tensor(horizon_s, device=dev))
        steps_needed = torch.clamp((length / env.dt).floor().long(), min=1)  # (N,)
        alive = torch.ones(n, dtype=torch.bool, device=dev)
        failed, fell = torch.zeros_like(alive), torch.zeros_like(alive)
        sums = {k: torch.zeros(n, device=dev) for k in ("mpjpe", "mpjpe_global", "anchor")}
        count = torch.zeros(n, device=dev)
        reason_ids = torch.full((n,), -1, dtype=torch.long, device=dev)
        for step in range(int(steps_needed.max())):
            obs, _, dones, _ = env.step(policy(obs))
            err, m = env.last_errors, alive.float()
            sums["mpjpe"] += err["body_pos"].mean(-1) * m
            sums["mpjpe_global"] += err["body_pos_global"].mean(-1) * m
            sums["anchor"] += err["anchor_pos"] * m
            count += m
            term = env.last_terminated & alive
            failed |= term
            fell |= term & env.last_reasons["anchor_height"]
            for i, r in enumerate(env.last_reasons.values()):
                reason_ids = torch.where(term & r & (reason_ids < 0), i, reason_ids)
            if recorder is not None and bool(alive[0]) and start == 0 and step % stride == 0:
                recorder.capture()
            alive &= ~(dones | (step + 1 >= steps_needed))
            if not bool(alive.any()):
                break
        names = list(env.last_reasons)
        for i in range(b):
            rid = int(reason_ids[i])
            reason = names[rid] if rid >= 0 else None
            if reason:
                reasons_total[reason] = reasons_total.get(reason, 0) + 1
            c = max(float(count[i]), 1.0)
            per_episode.append(
                {
                    "clip": lib.clip_names[int(clips[i])],
                    "success": not bool(failed[i]),
                    "fell": bool(fell[i]),
                    "termination": reason,
                    "steps": int(count[i]),
                    "mpjpe_m": float(sums["mpjpe"][i]) / c,
                    "mpjpe_global_m": float(sums["mpjpe_global"][i]) / c,
                    "anchor_error_m": float(sums["anchor"][i]) / c,
                }
            )
        bar.update(b)
    bar.close()
    mean = lambda k: sum(e[k] for e in per_episode) / max(len(per_episode), 1)  # noqa: E731
    steps = sum(e["steps"] for e in per_episode)
    frame_mean = lambda k: sum(e[k] * e["steps"] for e in per_episode) / max(steps, 1)  # noqa: E731
    report = {
        "num_episodes": len(per_episode),
        "num_clips": lib.num_clips,
        "horizon_s": horizon_s,
        "success_rate": mean("success"),
        "fall_rate": mean("fell"),
        "mean_body_pos_error_m": frame_mean("mpjpe_m"),
        "mean_body_pos_error_global_m": frame_mean("mpjpe_global_m"),
        "mean_anchor_error_m": frame_mean("anchor_error_m"),
        "terminations": reasons_total,
        "episodes": per_episode,
    }
    if recorder is not None and recorder.ok:
        saved = recorder.save(video_path, fps=1.0 / (env.dt * stride))
        report["video"] = str(saved) if saved else None
    return report


def write_report(path: str | Path, report: dict) -> Path:
    """Write ``report`` as indented JSON (atomically; stale temp files of this report are removed first)."""
    path = Path(path)
    clean_stale_tmp(path.parent, pattern=f".{path.name}.*.tmp")
    return atomic_write_text(path, json.dumps(report, indent=2) + "\n")
