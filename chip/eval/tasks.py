"""Stage-III evaluation: rollouts of a ``SkillTokenPolicy`` in a task env and the paper's metrics (Sec. 4, Table 1).

``rollouts`` runs one episode per requested room, ``env.num_envs`` at a time; success and Dist are the task's own
(``env.command.outcome``), Coll. the fraction of frames with a non-foot body pushing furniture, Fail. a fall.
``summarize`` averages them; ``markdown_table`` is one row in the task's Table-1 column group.
``evaluate_rooms`` is the evaluation of Stage III and of the baselines (protocol, rollouts, video, summaries);
``write_report`` their report files.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from chip.envs.tasks.command import EpisodeEnd
from chip.envs.tasks.registry import TaskConfig
from chip.utils.checkpoint import atomic_write_text


@torch.inference_mode()
def rollouts(
    env, policy, scenes: torch.Tensor, seed: int, video=None, progress: Callable[[int, int, int], None] | None = None
) -> list:
    """One episode per entry of ``scenes`` (room indices), ``env.num_envs`` at a time; a row per episode, its
    success and Dist by the task's own metric (``env.command.outcome``). ``policy.act(obs, generator)`` gives the
    actions (a ``SkillTokenPolicy``); ``video`` (a ``GoalVideo`` of world 0) records the first wave's world 0 until
    its episode ends; ``progress(wave, waves, episodes done)`` is called after each wave."""
    n, dev, rows, cmd = env.num_envs, env.device, [], env.command
    gen = torch.Generator(device=dev).manual_seed(seed)
    waves = scenes.split(n)
    for w, wave in enumerate(waves):
        e = wave.numel()
        obs = env.reset_and_observe(torch.arange(e, device=dev), scene_ids=wave.to(dev))
        alive = torch.zeros(n, dtype=torch.bool, device=dev)
        alive[:e] = True
        z = lambda dt=torch.float32: torch.zeros(n, dtype=dt, device=dev)  # noqa: E731
        frames, coll, d_nav, d_obj = z(), z(), z(), z()
        fell, reached, bad = z(torch.bool), z(torch.bool), z(torch.bool)
        for _ in range(env.max_episode_length + 1):
            if video is not None and bool(alive[0]) and len(rows) == 0:
                video.capture_task()
            obs, _, dones, _ = env.step(policy.act(obs, gen))
            m = cmd.metrics  # this step's values, before any reset
            frames += alive.float()
            coll += (alive & m["collision_frame"]).float()
            fell |= alive & m["fallen"]
            bad |= alive & env.failed
            reached |= alive & m["nav_success"]
            d_nav = torch.where(alive, m["d_nav"], d_nav)
            d_obj = torch.where(alive, m["d_obj_xy"], d_obj)
            alive &= ~dones
            if not bool(alive.any()):
                break
        success, dist = cmd.outcome(EpisodeEnd(reached, d_nav, d_obj, fell, env.cfg.success_radius))
        for i in range(e):
            rows.append(
                {
                    "scene": cmd.pools.scene_ids[int(wave[i])],
                    "success": bool(success[i]),
                    "dist_m": float(dist[i]),
                    "coll": float(coll[i] / frames[i].clamp(min=1)),
                    "fell": bool(fell[i]),
                    "bad_world": bool(bad[i]),
                    "steps": int(frames[i]),
                    "nav_reached": bool(reached[i]),
                }
            )
        if progress is not None:
            progress(w + 1, len(waves), len(rows))
    return rows


def eval_protocol(num_episodes: int, rooms: int, device: str, full: bool) -> tuple[int, str]:
    """(episodes, description): ``num_episodes`` if set; else the paper's 100 per room on CUDA or with ``full``,
    1 per room on the CPU (a run of minutes)."""
    if num_episodes:
        return num_episodes, f"{num_episodes} episodes (num_episodes=)"
    if full or device != "cpu":
        return 100 * rooms, "full: 100 episodes per room (the paper's protocol)"
    return rooms, "quick: 1 episode per room (the CPU default; full_protocol=true for the paper's 100 per room)"


def summarize(rows: list[dict]) -> dict:
    """The paper's metrics over episodes: Succ (%), Dist (m), Coll (fraction of frames), Fail (%)."""
    k = max(len(rows), 1)
    return {
        "episodes": len(rows),
        "succ_pct": 100.0 * sum(r["success"] for r in rows) / k,
        "dist_m": sum(r["dist_m"] for r in rows) / k,
        "coll": sum(r["coll"] for r in rows) / k,
        "fail_pct": 100.0 * sum(r["fell"] for r in rows) / k,
        "bad_world_pct": 100.0 * sum(r["bad_world"] for r in rows) / k,
    }


def markdown_table(task_cfg: TaskConfig, summary: dict, label: str) -> str:
    """One row in the paper's Table-1 layout: the task's column group (``table_column``; Coll. where
    ``report_collisions``)."""
    coll = task_cfg.report_collisions
    head = ["Succ. ↑", "Dist. ↓"] + (["Coll. ↓"] if coll else []) + ["Fail. ↓"]
    vals = (
        [f"{summary['succ_pct']:.1f}", f"{summary['dist_m']:.2f}"]
        + ([f"{summary['coll']:.2f}"] if coll else [])
        + [f"{summary['fail_pct']:.1f}"]
    )
    return (
        f"| Method | {task_cfg.table_column}: " + " | ".join(head) + " |\n|" + "---|" * (len(head) + 1) + "\n"
        f"| {label} | " + " | ".join(vals) + " |\n"
    )


@dataclass
class TaskEval:
    """What ``evaluate_rooms`` measured: the env it built, the protocol's description, a row per episode and
    ``report`` (the report's measured fields)."""

    env: object
    protocol: str
    rows: list[dict]
    report: dict

    @property
    def summary(self) -> dict:
        return self.report["summary"]


def evaluate_rooms(
    cfg,
    env_cfg,
    device: str,
    make_env: Callable[[int], object],
    policy,
    what: str,
    prefix: str,
    duration: Callable[[float], str],
    video_path: Path | None = None,
    make_video: Callable[[object], object] | None = None,
) -> TaskEval:
    """The evaluation of ``policy`` in the rooms of ``env_cfg`` (``cfg``: the eval config's ``split``,
    ``num_episodes``, ``full_protocol``, ``num_envs``, ``seed``): the protocol (said), ``make_env(num_envs)``,
    one line per wave with its ETA (``duration`` formats it), ``make_video(env)`` saved to ``video_path``."""
    rooms = len(env_cfg.scenes) if env_cfg.scenes else (40 if cfg.split == "train" else 10)
    num, protocol = eval_protocol(cfg.num_episodes, rooms, device, bool(cfg.get("full_protocol", False)))
    print(f"[{prefix}] eval {what} ({cfg.split}, {rooms} rooms): {protocol}", flush=True)
    env = make_env(min(cfg.num_envs, num))
    scenes = torch.arange(num, device=device) % env.command.pools.num_scenes
    video = make_video(env) if make_video is not None else None
    t0 = time.time()

    def progress(wave: int, waves: int, done: int) -> None:
        per_wave = (time.time() - t0) / wave
        print(
            f"[{prefix}] eval wave {wave}/{waves}: {done}/{scenes.numel()} episodes · "
            f"{per_wave:.1f} s/wave · ETA {duration(per_wave * (waves - wave))}",
            flush=True,
        )

    rows = rollouts(env, policy, scenes, cfg.seed, video, progress)
    per_scene: dict[str, list[dict]] = {}
    for r in rows:
        per_scene.setdefault(r["scene"], []).append(r)
    scenes_summary = {s: summarize(v) for s, v in sorted(per_scene.items())}
    report = {"summary": summarize(rows), "per_scene": scenes_summary, "episodes": rows}
    if video is not None:
        saved = video.save(video_path, fps=1.0 / env.dt)
        report["video"] = str(saved) if saved else None
    return TaskEval(env, protocol, rows, report)


def write_report(
    report: dict, json_path: Path, md_path: Path, marker: str, task_cfg: TaskConfig, label: str, prefix: str
) -> None:
    """The JSON report and its markdown table (first line ``marker``), then the figures in one line."""
    s, task, split = report["summary"], report["task"], report["split"]
    atomic_write_text(json_path, json.dumps(report, indent=1))
    head = f"{marker}\n{task}, split={split}, {s['episodes']} episodes ({report['protocol']}), "
    head += f"device={report['device']}"
    atomic_write_text(md_path, f"{head}\n\n" + markdown_table(task_cfg, s, label))
    print(
        f"[{prefix}] {task} ({split}): Succ {s['succ_pct']:.1f}% Dist {s['dist_m']:.2f} m "
        f"Coll {s['coll']:.3f} Fail {s['fail_pct']:.1f}%; written to {json_path} and {md_path}"
    )
