"""Stage III: post-train the Stage-II prior on a task with prior-regularised PPO (paper Sec. 3.5), and evaluate.

Top to bottom: loading Stage II (prior p_θ, decoder D_ψ, codebook, BPS, schema), the task env and the policy
context, ``train`` (the rollout/update loop of ``chip.algorithms.post_training``), the checkpoint, then
``evaluate`` (the paper's Succ / Dist / Coll / Fail). Choices are listed in docs/stage3.md.

Per control step: the context (``TaskContext``) and the s^prop history → π_φ samples a token → D_ψ(s^prop, e_q)
gives the Stage-I action u → ``env.step(u)`` (the env maps u to PD targets).
"""

from __future__ import annotations

import datetime
import json
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from chip import REPO_ROOT
from chip.algorithms.post_training import PostTraining, PostTrainingConfig, TaskCritic
from chip.envs.tasks.config import TaskEnvConfig, check_task
from chip.envs.tasks.context import TaskContext, prompt_embeddings
from chip.envs.tasks.env import make_task_env
from chip.models.prior import InteractionPrior, PriorConfig, upgrade_prior_state
from chip.policies.policy import load_checked
from chip.stages.run_control import (
    GracefulInterrupt,
    IterationReport,
    announce_setup,
    check_finite,
    format_duration,
    signal_number,
)
from chip.stages.stage1 import TrainingInterrupted, record_config, resolve_device
from chip.stages.stage2 import CHECKPOINT_KIND as STAGE2_KIND
from chip.stages.stage2 import load_models, push_history
from chip.stages.stage3_config import validate_stage3_config, validate_stage3_eval_config
from chip.utils.checkpoint import (
    CheckpointError,
    RunDirLock,
    clean_stale_tmp,
    save_checkpoint,
)
from chip.utils.config import ConfigError
from chip.utils.content_hash import with_content_hash

CHECKPOINT_KIND = "chip.stage3"
CRITIC_GROUPS = ("privileged", "goal", "height")
STAGE2_KEYS = ("student_state_dict", "student_config", "prior_state_dict", "prior_config", "bps_state_dict",
               "context_schema")  # fmt: skip


# ------------------------------------------------------------------------------------------- Stage II + env
def _path(p: str) -> Path:
    path = Path(p)
    return path if path.is_absolute() or path.exists() else REPO_ROOT / p


def load_stage2(path: str, device: str):
    """(ckpt, student, prior, bps, schema) of a Stage-II checkpoint; the student (decoder + codebook) frozen."""
    ckpt = load_checked(_path(path), STAGE2_KIND, map_location=device)
    student, prior, bps, schema = load_models(ckpt, device)
    return ckpt, student.requires_grad_(False), prior, bps, schema


def env_config(node) -> TaskEnvConfig:
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TaskEnvConfig), node))


def build_env(task: str, env_cfg: TaskEnvConfig, prior: InteractionPrior, num_envs: int, device: str, seed: int):
    env = make_task_env(task, env_cfg, num_envs, device, seed)
    size = env.obs_schema["proprio"]["size"]
    if size != prior.cfg.prop_dim:
        raise CheckpointError(f"the prior reads s^prop of size {prior.cfg.prop_dim}, the task env gives {size}")
    return env


def text_enabled(task: str, requested: bool | None, schema, text_trained: bool) -> bool:
    """Whether the relocation phase carries text: never in navigation (no relocation phase); ``env.text=null``
    (auto) = the prior has a text modality *and* Stage II trained it (its corpus held embeddings); ``true`` on a
    prior without a trained text modality is an error (an untrained token would enter π and the CFG reference)."""
    usable = "text" in schema.names and text_trained
    if task == "navigation":
        return False
    if requested is None:
        return usable
    if requested and not usable:
        why = "has no text modality" if "text" not in schema.names else "never saw text (its corpus held no embeddings)"
        raise ConfigError(f"env.text=true but the Stage-II prior {why}; leave env.text unset (auto) or false")
    return bool(requested)


def task_prompts(env_cfg: TaskEnvConfig, schema) -> torch.Tensor | None:
    """(4, D) prompt embeddings when the relocation phase uses text (``env.text`` resolved by ``text_enabled``)."""
    if not env_cfg.text or "text" not in schema.names:
        return None
    try:
        return prompt_embeddings(schema.dim("text"))
    except ImportError as e:
        raise ConfigError(f"env.text=true needs the text encoder ({e}); or run with env.text=false") from e


def decode_tokens(student, hist: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
    """Actions (N, A) = D_ψ(s^prop_t, e_q) of tokens (N,); s^prop_t = the *current* frame, the newest (last) of the
    history (N, H, P) that π_φ read (``push_history`` keeps it equal to this step's observation)."""
    with torch.no_grad():
        return student.decode(hist[:, -1], tokens)


def critic_inputs(obs) -> dict[str, torch.Tensor]:
    return {g: obs[g] for g in CRITIC_GROUPS}


# ------------------------------------------------------------------------------------------- train
def train(cfg: DictConfig) -> Path:
    """Post-train the prior of ``cfg.prior`` on ``cfg.task`` (or continue ``cfg.resume``); returns the last
    checkpoint path. SIGINT/SIGTERM save the last finished iteration and raise ``TrainingInterrupted``."""
    from torch.utils.tensorboard import SummaryWriter

    check_task(cfg.task)
    device = resolve_device(cfg.device)
    announce_setup("stage3", cfg, device)  # resolves num_envs=0 (auto) before the checks
    validate_stage3_config(cfg)
    torch.manual_seed(cfg.seed)
    run_config = OmegaConf.to_container(cfg, resolve=True)
    ckpt = load_checked(_path(cfg.resume), CHECKPOINT_KIND, map_location=device) if cfg.resume else None
    if ckpt is not None and ckpt["task"] != cfg.task:
        raise ConfigError(f"task={cfg.task} but {cfg.resume} was post-trained on {ckpt['task']}; pass task={ckpt['task']}")
    if cfg.run_dir:
        run_dir = Path(cfg.run_dir)
    elif ckpt is not None:
        run_dir = _path(cfg.resume).resolve().parent
    else:
        run_dir = REPO_ROOT / "runs" / "stage3" / cfg.task / datetime.datetime.now().strftime("%Y%m%d_%H%M%S")

    if ckpt is None:
        ckpt2, student, prior, bps, schema = load_stage2(cfg.prior, device)
        policy = None
    else:  # the Stage-III checkpoint carries the frozen Stage-II parts
        ckpt2 = ckpt
        student, prior, bps, schema = load_models(ckpt, device)
        student.requires_grad_(False)
        policy = load_policy(ckpt, device)
    env_cfg = env_config(cfg.env)
    env_cfg.text = text_enabled(cfg.task, env_cfg.text, schema, bool(ckpt2.get("text_trained", False)))
    run_config["env"]["text"] = env_cfg.text
    env = build_env(cfg.task, env_cfg, prior, cfg.num_envs, device, cfg.seed)
    prompts = ckpt.get("prompts") if ckpt is not None and env_cfg.text else task_prompts(env_cfg, schema)
    context = TaskContext(env, schema, bps, prompts)
    obs = env.get_observations()
    c = cfg.critic
    critic = TaskCritic({g: env.obs_schema[g]["size"] for g in CRITIC_GROUPS}, c.d_model, c.n_layers, c.n_heads,
                        c.d_ff, tuple(c.head)).to(device)  # fmt: skip
    alg = PostTraining(prior, critic, PostTrainingConfig(**OmegaConf.to_container(cfg.ppo)), policy)
    start_it = 0
    if ckpt is not None:
        alg.load_state_dict(ckpt)
        start_it = int(ckpt["iteration"]) + 1
        print(f"[stage3] resumed {cfg.resume} at iteration {start_it}")
    gen = torch.Generator(device=device).manual_seed(cfg.seed + start_it)
    hist_len, horizon = prior.cfg.history, cfg.ppo.num_steps_per_env
    state = {"obs": obs, "hist": obs["proprio"][:, None].repeat(1, hist_len, 1),  # (N, H, P)
             "ep_return": torch.zeros(env.num_envs, device=device)}  # fmt: skip
    print(f"[stage3] task={cfg.task} envs={env.num_envs} rooms={env.command.pools.num_scenes} ({env_cfg.split}) "
          f"context={list(schema.names)} text={env_cfg.text} kl_coef={cfg.ppo.kl_coef} "
          f"prior_context={cfg.ppo.prior_context} run_dir={run_dir}")  # fmt: skip

    def collect() -> tuple[dict, float]:
        """One rollout of ``horizon`` steps into ``alg.storage``; (per-term log means, seconds)."""
        start, logs = time.time(), {}
        obs, hist, ep_return = state["obs"], state["hist"], state["ep_return"]
        done_sum, done_count = torch.zeros((), device=device), torch.zeros((), device=device)
        for _ in range(horizon):
            ctx, avail = context()
            tokens = alg.act(hist, ctx, avail, critic_inputs(obs), gen)
            obs, reward, dones, extras = env.step(decode_tokens(student, hist, tokens))
            alg.process_env_step(reward, dones, extras["time_outs"])
            hist = push_history(hist, obs["proprio"], dones)
            ep_return += reward
            done_sum += (ep_return * dones).sum()
            done_count += dones.sum()
            ep_return = torch.where(dones, 0.0, ep_return)
            for k, v in extras["log"].items():  # summed on the device: one host read per iteration
                logs[k] = logs.get(k, 0.0) + torch.as_tensor(v, device=device) / horizon
        state.update(obs=obs, hist=hist, ep_return=ep_return)
        logs = {k: float(v) for k, v in logs.items()}
        if int(done_count):
            logs["episode_return"] = float(done_sum / done_count)
        return logs, time.time() - start

    def checkpoint(it: int) -> Path:
        return save(run_dir / f"model_{it}.pt", alg, ckpt2, env.obs_schema, cfg.task, prompts, run_config, it)

    with RunDirLock(run_dir), GracefulInterrupt() as stop:
        clean_stale_tmp(run_dir)
        record_config(run_dir, run_config, start_it, str(cfg.resume) if cfg.resume else None)
        writer = SummaryWriter(str(run_dir))
        report = IterationReport("stage3", start_it, cfg.max_iterations)
        path, done, saved = None, start_it - 1, None  # done: the last iteration whose update completed
        print("[stage3] collecting the first rollout; then one line per iteration with its ETA", flush=True)
        try:
            for it in range(start_it, start_it + cfg.max_iterations):
                alg.storage_reset()  # an interrupted rollout leaves a partial storage behind
                logs, collect_s = collect()
                with stop.critical():  # the update and the counter advance together
                    alg.compute_returns(critic_inputs(state["obs"]))
                    stats = alg.update()
                    check_finite(stats, it, "stage3", path)
                    done = it
                stats["env_steps_per_s"] = horizon * env.num_envs / max(collect_s, 1e-9)
                for k, v in {**{f"Stage3/{k}": v for k, v in stats.items()}, **logs}.items():
                    writer.add_scalar(k, v, it)
                report.print(it, {**stats, **logs}, ("episode_return", "surrogate", "value", "kl_prior", "entropy",
                                                     "env_steps_per_s"))  # fmt: skip
                if (it + 1) % cfg.save_interval == 0 or it + 1 == start_it + cfg.max_iterations:
                    with stop.critical():
                        path, saved = checkpoint(it), it
        except KeyboardInterrupt as e:  # Ctrl-C / SIGTERM: keep the last finished iteration
            stop.restore()
            if done >= start_it and saved != done:
                path = checkpoint(done)
            writer.flush()
            print(f"[stage3] interrupted after iteration {done}; saved {path}")
            raise TrainingInterrupted(signal_number(e), path) from None
        finally:
            writer.close()
    print(f"[stage3] done; checkpoint {path}")
    return path


def save(path: Path, alg: PostTraining, ckpt2: dict, obs_schema: dict, task: str, prompts, run_config: dict,
         iteration: int) -> Path:  # fmt: skip
    """The Stage-III checkpoint (weights-only loadable): π_φ, critic, optimizer + the frozen Stage-II parts."""
    stage2 = {k: ckpt2[k] for k in STAGE2_KEYS}  # the frozen parts, in the current schema layout (the prior's)
    stage2.update(prior_state_dict=alg.prior.state_dict(), context_schema=alg.prior.schema.to_dict())
    state = {**alg.state_dict(), **stage2, "obs_schema": obs_schema, "task": task, "prompts": prompts,
             "text_trained": bool(ckpt2.get("text_trained", False)),
             "stage2_checkpoint": str(run_config.get("prior"))}  # fmt: skip
    state = with_content_hash(state, CHECKPOINT_KIND, iteration, run_config)
    return save_checkpoint(path, state, run_config, CHECKPOINT_KIND, iteration)


def load_policy(ckpt: dict, device: str) -> InteractionPrior:
    """π_φ of a Stage-III checkpoint (the prior's architecture with the post-trained weights)."""
    from chip.context import ContextSchema

    schema, state = upgrade_prior_state(ckpt["context_schema"], ckpt["policy_state_dict"])
    policy = InteractionPrior(PriorConfig(**ckpt["prior_config"]), ContextSchema.from_dict(schema))
    policy.load_state_dict(state)
    return policy.to(device).eval()


# ------------------------------------------------------------------------------------------- evaluate
def episode_outcome(task: str, reached: torch.Tensor, d_nav: torch.Tensor, d_obj_xy: torch.Tensor,
                    fell: torch.Tensor, radius: float) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Success (E,) bool and Dist (E,) [m] of finished rollouts (docs/stage3.md, "metrics").

    navigation: reached the 0.15 m region (xy) and did not fall; Dist = final base→target xy distance.
    relocation: final object→target xy distance < 0.15 m, no fall; compositional: the navigation phase
    completed *and* the relocation criterion; Dist = final object→target xy distance."""
    if task == "navigation":
        return reached & ~fell, d_nav
    ok = (d_obj_xy < radius) & ~fell
    return (ok & reached if task == "compositional" else ok), d_obj_xy


@torch.inference_mode()
def rollouts(env, policy, student, context, task: str, scenes: torch.Tensor, temperature: float, seed: int,
             video=None) -> list:  # fmt: skip
    """One episode per entry of ``scenes`` (room indices), ``env.num_envs`` at a time; a row per episode.
    ``video`` (a ``GoalVideo`` of world 0) records the first wave's world 0 until its episode ends."""
    n, dev, rows = env.num_envs, env.device, []
    gen = torch.Generator(device=dev).manual_seed(seed)
    radius = env.cfg.success_radius
    waves, t0 = scenes.split(n), time.time()
    for w, wave in enumerate(waves):
        e = wave.numel()
        ids = torch.arange(e, device=dev)
        obs = env.reset_and_observe(ids, scene_ids=wave.to(dev))
        hist = obs["proprio"][:, None].repeat(1, policy.cfg.history, 1)
        alive = torch.zeros(n, dtype=torch.bool, device=dev)
        alive[:e] = True
        z = lambda dt=torch.float32: torch.zeros(n, dtype=dt, device=dev)  # noqa: E731
        frames, coll, d_nav, d_obj = z(), z(), z(), z()
        fell, reached, bad = z(torch.bool), z(torch.bool), z(torch.bool)
        for _ in range(env.max_episode_length + 1):
            if video is not None and bool(alive[0]) and len(rows) == 0:
                video.capture_task()
            ctx, avail = context()
            logits = policy(hist, ctx, avail, drop=False)
            tokens = torch.multinomial(torch.softmax(logits / temperature, -1), 1, generator=gen)[:, 0]
            obs, _, dones, _ = env.step(decode_tokens(student, hist, tokens))
            m = env.command.metrics  # this step's values, before any reset
            frames += alive.float()
            coll += (alive & m["collision_frame"]).float()
            fell |= alive & m["fallen"]
            bad |= alive & env.failed
            reached |= alive & m["nav_success"]
            d_nav = torch.where(alive, m["d_nav"], d_nav)
            d_obj = torch.where(alive, m["d_obj_xy"], d_obj)
            alive &= ~dones
            hist = push_history(hist, obs["proprio"], dones)
            if not bool(alive.any()):
                break
        success, dist = episode_outcome(task, reached, d_nav, d_obj, fell, radius)
        for i in range(e):
            rows.append({"scene": env.command.pools.scene_ids[int(wave[i])], "success": bool(success[i]),
                         "dist_m": float(dist[i]), "coll": float(coll[i] / frames[i].clamp(min=1)),
                         "fell": bool(fell[i]), "bad_world": bool(bad[i]), "steps": int(frames[i]),
                         "nav_reached": bool(reached[i])})  # fmt: skip
        per_wave = (time.time() - t0) / (w + 1)
        print(f"[stage3] eval wave {w + 1}/{len(waves)}: {len(rows)}/{scenes.numel()} episodes · "
              f"{per_wave:.1f} s/wave · ETA {format_duration(per_wave * (len(waves) - w - 1))}", flush=True)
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
    return {"episodes": len(rows), "succ_pct": 100.0 * sum(r["success"] for r in rows) / k,
            "dist_m": sum(r["dist_m"] for r in rows) / k, "coll": sum(r["coll"] for r in rows) / k,
            "fail_pct": 100.0 * sum(r["fell"] for r in rows) / k,
            "bad_world_pct": 100.0 * sum(r["bad_world"] for r in rows) / k}  # fmt: skip


def markdown_table(task: str, summary: dict, label: str) -> str:
    """One row in the paper's Table-1 layout (columns of ``task`` only)."""
    cols = {"navigation": ("Scene Nav.", True), "relocation": ("Object Reloc.", False),
            "compositional": ("Compositional", True)}  # fmt: skip
    name, coll = cols[task]
    head = ["Succ. ↑", "Dist. ↓"] + (["Coll. ↓"] if coll else []) + ["Fail. ↓"]
    vals = [f"{summary['succ_pct']:.1f}", f"{summary['dist_m']:.2f}"] + \
        ([f"{summary['coll']:.2f}"] if coll else []) + [f"{summary['fail_pct']:.1f}"]  # fmt: skip
    return (f"| Method | {name}: " + " | ".join(head) + " |\n|" + "---|" * (len(head) + 1) + "\n"
            f"| {label} | " + " | ".join(vals) + " |\n")  # fmt: skip


def evaluate(cfg: DictConfig) -> dict:
    """Roll out π_φ (or, with ``prior=`` only, the Stage-II prior) on ``cfg.task`` in the rooms of ``cfg.split``."""
    validate_stage3_eval_config(cfg)
    check_task(cfg.task)
    device = resolve_device(cfg.device)
    if cfg.checkpoint:
        ckpt = load_checked(_path(cfg.checkpoint), CHECKPOINT_KIND, map_location=device)
        student, _, bps, schema = load_models(ckpt, device)
        policy, label = load_policy(ckpt, device), f"CHIP (post-trained on {ckpt['task']})"
        env_node = dict(ckpt["config"].get("env", {}))
        if ckpt["task"] != cfg.task:  # another task's defaults (episode length, rewards, terminations)
            env_node.update(episode_length_s=0.0, rewards={}, terminations={})
        prompts, out_dir = ckpt.get("prompts"), Path(cfg.checkpoint).resolve().parent
    else:
        ckpt, student, policy, bps, schema = load_stage2(cfg.prior, device)
        env_node, prompts, label = {}, None, "Pretrained prior only"
        out_dir = Path(cfg.prior).resolve().parent
    env_cfg = env_config(env_node)
    env_cfg.split, env_cfg.scenes = cfg.split, list(cfg.scenes) if cfg.scenes else None
    trained_text = bool(ckpt.get("text_trained", False)) or prompts is not None
    if cfg.checkpoint and cfg.text is None:  # as trained: the checkpoint's prompts, if any
        env_cfg.text = prompts is not None and cfg.task != "navigation"
    else:
        env_cfg.text = text_enabled(cfg.task, cfg.text, schema, trained_text)
    if env_cfg.text and prompts is None:
        prompts = task_prompts(env_cfg, schema)
    if not env_cfg.text:
        prompts = None
    rooms = len(env_cfg.scenes) if env_cfg.scenes else (40 if cfg.split == "train" else 10)
    num, protocol = eval_protocol(cfg.num_episodes, rooms, device, bool(cfg.get("full_protocol", False)))
    print(f"[stage3] eval {cfg.task} ({cfg.split}, {rooms} rooms): {protocol}", flush=True)
    env = build_env(cfg.task, env_cfg, policy, min(cfg.num_envs, num), device, cfg.seed)
    context = TaskContext(env, schema, bps, prompts)
    scenes = torch.arange(num, device=device) % env.command.pools.num_scenes
    out = Path(cfg.output) if cfg.output else out_dir / f"eval_stage3_{cfg.task}_{cfg.split}.json"
    video = None
    if cfg.video:
        from chip.stages.stage3_video import GoalVideo

        video = GoalVideo(env, 0, cfg.video_width, cfg.video_height)
    rows = rollouts(env, policy, student, context, cfg.task, scenes, cfg.temperature, cfg.seed, video)
    per_scene = {}
    for r in rows:
        per_scene.setdefault(r["scene"], []).append(r)
    summary = summarize(rows)
    report = {"task": cfg.task, "split": cfg.split, "protocol": protocol, "label": label, "checkpoint": cfg.checkpoint, "prior": cfg.prior,
              "device": device, "temperature": cfg.temperature, "episode_length_s": env_cfg.episode_length_s,
              "summary": summary, "per_scene": {s: summarize(v) for s, v in sorted(per_scene.items())},
              "episodes": rows}  # fmt: skip
    if video is not None:
        saved = video.save(Path(cfg.video_path) if cfg.video_path else out.with_suffix(".mp4"), fps=1.0 / env.dt)
        report["video"] = str(saved) if saved else None
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    out.with_suffix(".md").write_text(f"{cfg.task}, split={cfg.split}, {summary['episodes']} episodes ({protocol}), "
                                      f"device={device}\n\n" + markdown_table(cfg.task, summary, label))  # fmt: skip
    print(f"[stage3] {cfg.task} ({cfg.split}): Succ {summary['succ_pct']:.1f}% Dist {summary['dist_m']:.2f} m "
          f"Coll {summary['coll']:.3f} Fail {summary['fail_pct']:.1f}%; written to {out}")  # fmt: skip
    return report


__all__ = ["CHECKPOINT_KIND", "evaluate", "train"]
