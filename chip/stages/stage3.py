"""Stage III: post-train the Stage-II prior on a task with prior-regularised PPO (paper Sec. 3.5), and evaluate.

Wiring only: the Stage-II parts (``chip.policies.skill``), the registered task's env (``chip.envs.tasks``), one
``SkillTokenPolicy`` (token head π_φ + frozen decoder), ``chip.algorithms.post_training``, the checkpoint, then
``evaluate`` (the loop and the paper's Succ / Dist / Coll / Fail: ``chip.eval.tasks``; the report files here). Choices are listed in docs/stage3.md.

One control step, training and evaluation alike (the env provides the context tokens and the s^prop history as
its observation groups ``context`` and ``proprio_history``):

    actions = alg.act(obs)            # eval: policy.act(obs)
    obs, reward, dones, extras = env.step(actions)
"""

from __future__ import annotations

import copy
import datetime
import json
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from chip import REPO_ROOT
from chip.algorithms.post_training import PostTraining, PostTrainingConfig, TaskCritic, TaskCriticConfig
from chip.envs.tasks.config import TaskEnvConfig
from chip.envs.tasks.context import prompt_embeddings
from chip.envs.tasks.env import make_task_env
from chip.envs.tasks.registry import TaskConfig, task_class, task_config
from chip.eval.tasks import eval_protocol, markdown_table, rollouts, summarize
from chip.policies.skill import STAGE2_KIND, load_stage2_models, trained_record, untrained_modalities
from chip.policies.skill_token import SkillTokenPolicy, load_token_head
from chip.stages.run_control import (
    GracefulInterrupt,
    IterationReport,
    TrainingInterrupted,
    announce_setup,
    check_finite,
    format_duration,
    record_config,
    resolve_device,
    signal_number,
)
from chip.stages.stage3_config import (
    upgrade_stage3_config,
    validate_stage3_config,
    validate_stage3_eval_config,
)
from chip.utils.checkpoint import (
    CheckpointError,
    OutputExists,
    RunDirLock,
    atomic_write_text,
    check_writable_dir,
    clean_stale_tmp,
    load_checkpoint,
    refuse_existing_run,
    refuse_resume_overwrite,
    refuse_to_replace,
    restore_rng_state,
    rng_state,
    save_checkpoint,
)
from chip.utils.config import ConfigError

CHECKPOINT_KIND = "chip.stage3"
REPORT_KIND = "chip.eval.stage3"  # the ``kind`` of the eval's JSON report (``refuse_to_replace`` recognises it)
MD_MARKER = f"<!-- {REPORT_KIND} -->"  # first line of the eval's markdown table (its own file, never the JSON)
STAGE2_KEYS = ("student_state_dict", "student_config", "prior_state_dict", "prior_config", "bps_state_dict",
               "context_schema")  # fmt: skip


# ------------------------------------------------------------------------------------------- Stage II + env
def _path(p: str) -> Path:
    path = Path(p)
    return path if path.is_absolute() or path.exists() else REPO_ROOT / p


def env_config(node) -> TaskEnvConfig:
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TaskEnvConfig), node))


def build_env(task: str, task_cfg: TaskConfig, env_cfg: TaskEnvConfig, policy: SkillTokenPolicy, prompts,
              num_envs: int, device: str, seed: int):  # fmt: skip
    """The task env with the observation groups ``policy`` reads (its context schema, BPS and history length)."""
    env = make_task_env(task, env_cfg, num_envs, device, seed, task_cfg, (policy.schema, policy.bps, prompts),
                        policy.history)  # fmt: skip
    size = env.obs_schema["proprio"]["size"]
    if size != policy.prop_dim:
        raise CheckpointError(f"the prior reads s^prop of size {policy.prop_dim}, the task env gives {size}")
    return env


def text_enabled(task: str, requested: bool | None, schema, text_trained: bool) -> bool:
    """Whether the relocation phase carries text: never in a task without objects (no relocation phase);
    ``env.text=null`` (auto) = the prior has a text modality *and* Stage II trained it (its corpus held
    embeddings); ``true`` on a prior without a trained text modality is an error (an untrained token would enter
    π and the CFG reference)."""
    usable = "text" in schema.names and text_trained
    if not task_class(task).uses_objects:
        return False
    if requested is None:
        return usable
    if requested and not usable:
        why = "has no text modality" if "text" not in schema.names else "never saw text (its corpus held no embeddings)"
        raise ConfigError(f"env.text=true but the Stage-II prior {why}; leave env.text unset (auto) or false")
    return bool(requested)


def check_modalities(ckpt2: dict, schema, task_cfg: TaskConfig, source: str) -> tuple[str, ...]:
    """The modalities Stage II never trained (``untrained_modalities``: Stage III masks them, δ = 0, for π_φ, the
    CFG reference and the KL), said in one line; one the task requires (``task_cfg.required_modalities``) or
    the schema lacks is a ``ConfigError`` line instead."""
    untrained = untrained_modalities(ckpt2, schema, source)
    bad = [m for m in task_cfg.required_modalities if m in untrained or m not in schema.names]
    if bad:
        raise ConfigError(f"task_cfg.required_modalities: the Stage-II prior of {source} never trained {bad} "
                          f"(trained_modalities {trained_record(ckpt2, source)[0]}); distil with the experts that "
                          "provide them, or drop them from task_cfg.required_modalities")  # fmt: skip
    if untrained:
        print(f"[stage3] modalities {list(untrained)} have no Stage-II sample in {source}: masked (δ = 0) for the "
              "policy, the CFG reference and the KL")  # fmt: skip
    return untrained


def unseen_objects(task: str, objects, ckpt2: dict, source: str) -> list[str]:
    """``objects`` (asset ids) of an object task whose category no Stage-II sample saw through BPS/proximity
    (``trained_objects`` count 0); none for a task without objects."""
    from chip.motion.categories import OBJECT_CATEGORY

    if not task_class(task).uses_objects:
        return []
    seen = trained_record(ckpt2, source)[1]
    return [o for o in objects if int(seen.get(OBJECT_CATEGORY.get(o, o), 0)) <= 0]


def check_objects(task: str, objects, ckpt2: dict, allow: bool, source: str) -> list[str]:
    """``unseen_objects``: a ``ConfigError`` line naming them, or with ``allow`` one warning line; returns them."""
    unseen = unseen_objects(task, objects, ckpt2, source)
    if unseen and not allow:
        raise ConfigError(f"env.objects: the Stage-II prior of {source} never saw objects {unseen} (trained_objects "
                          f"{trained_record(ckpt2, source)[1]}); pass env.objects=[...] without them, or "
                          "allow_unseen_objects=true")  # fmt: skip
    if unseen:
        print(f"[stage3] warning: allow_unseen_objects=true: task {task} samples objects {unseen} that the Stage-II "
              "prior never saw (recorded as unseen_objects in the run config and checkpoint)")  # fmt: skip
    return unseen


def task_prompts(env_cfg: TaskEnvConfig, schema) -> torch.Tensor | None:
    """(4, D) prompt embeddings when the relocation phase uses text (``env.text`` resolved by ``text_enabled``)."""
    if not env_cfg.text or "text" not in schema.names:
        return None
    try:
        return prompt_embeddings(schema.dim("text"))
    except ImportError as e:
        raise ConfigError(f"env.text=true needs the text encoder ({e}); or run with env.text=false") from e


def typed_task_config(task: str, overrides) -> TaskConfig:
    """The task's typed config with the ``task_cfg`` overrides; a bad field is one ``ConfigError`` line."""
    try:
        return task_config(task, OmegaConf.to_container(overrides) if isinstance(overrides, DictConfig) else overrides)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def resumed_stage2_source(ckpt: dict, cfg) -> str | None:
    """The Stage-II checkpoint a resumed Stage-III run was post-trained from (its parts are carried by ``ckpt``):
    kept in the run config and every new checkpoint. A different ``prior_checkpoint=`` is not used; said."""
    came_from = ckpt.get("stage2_checkpoint")
    if came_from in (None, "None"):
        came_from = upgrade_stage3_config(ckpt.get("config", {})).get("prior_checkpoint")
    if cfg.prior_checkpoint and came_from and str(cfg.prior_checkpoint) != str(came_from):
        print(f"[stage3] prior_checkpoint={cfg.prior_checkpoint} is not used by a resume: the Stage-II parts come "
              f"from {cfg.resume} (post-trained from {came_from})")  # fmt: skip
    return came_from


# ------------------------------------------------------------------------------------------- train
def train(cfg: DictConfig) -> Path:
    """Post-train the prior of ``cfg.prior_checkpoint`` on ``cfg.task`` (or continue ``cfg.resume``); returns the last
    checkpoint path. SIGINT/SIGTERM save the last finished iteration and raise ``TrainingInterrupted``."""
    from torch.utils.tensorboard import SummaryWriter

    task_cfg = typed_task_config(cfg.task, cfg.get("task_cfg"))
    device = resolve_device(cfg.device)
    announce_setup("stage3", cfg, device, num_steps_per_env=cfg.ppo.num_steps_per_env)  # num_envs=0 -> auto
    validate_stage3_config(cfg)
    torch.manual_seed(cfg.seed)
    run_config = OmegaConf.to_container(cfg, resolve=True)
    ckpt = load_checkpoint(_path(cfg.resume), CHECKPOINT_KIND, map_location=device) if cfg.resume else None
    if ckpt is not None and ckpt["task"] != cfg.task:
        raise ConfigError(f"task={cfg.task} but {cfg.resume} was post-trained on {ckpt['task']}; pass task={ckpt['task']}")
    if cfg.run_dir:
        run_dir = Path(cfg.run_dir)
    elif ckpt is not None:
        run_dir = _path(cfg.resume).resolve().parent
    else:
        run_dir = REPO_ROOT / "runs" / "stage3" / cfg.task / datetime.datetime.now().strftime("%Y%m%d_%H%M%S")
    if ckpt is None:  # a fresh run never mixes its files with another run's
        refuse_existing_run(run_dir)
    else:  # a resume never writes over newer checkpoints (of its run or of another run in run_dir)
        refuse_resume_overwrite(run_dir, cfg.resume, ckpt["iteration"])
        run_config["prior_checkpoint"] = resumed_stage2_source(ckpt, cfg)  # the Stage-II checkpoint it came from
    check_writable_dir(run_dir, "run_dir")

    # the Stage-II parts (a Stage-III checkpoint carries them too); the token head π_φ: a copy of the prior or
    # the checkpoint's post-trained weights
    ckpt2 = ckpt if ckpt is not None else load_checkpoint(_path(cfg.prior_checkpoint), STAGE2_KIND,
                                                             map_location=device)  # fmt: skip
    source = str(cfg.resume or cfg.prior_checkpoint)
    student, prior, bps, schema = load_stage2_models(ckpt2, device)
    masked = check_modalities(ckpt2, schema, task_cfg, source)
    env_cfg = env_config(cfg.env)
    unseen = check_objects(cfg.task, env_cfg.objects, ckpt2, bool(cfg.allow_unseen_objects), source)
    run_config["stage2_coverage"] = {"masked_modalities": list(masked), "unseen_objects": unseen}
    head = copy.deepcopy(prior) if ckpt is None else load_token_head(ckpt, "policy_state_dict").to(device)
    policy = SkillTokenPolicy(head, student, schema, bps, masked=masked)
    env_cfg.text = text_enabled(cfg.task, env_cfg.text, schema, "text" not in masked)
    run_config["env"]["text"] = env_cfg.text
    prompts = ckpt.get("prompts") if ckpt is not None and env_cfg.text else task_prompts(env_cfg, schema)
    env = build_env(cfg.task, task_cfg, env_cfg, policy, prompts, cfg.num_envs, device, cfg.seed)
    critic_groups = ("privileged", "goal", "height")
    critic = TaskCritic({g: env.obs_schema[g]["size"] for g in critic_groups},
                        TaskCriticConfig(**OmegaConf.to_container(cfg.critic))).to(device)  # fmt: skip
    alg = PostTraining(prior, critic, PostTrainingConfig(**OmegaConf.to_container(cfg.ppo)), policy)
    start_it = 0
    if ckpt is not None:
        alg.load_state_dict(ckpt)
        for group in alg.optimizer.param_groups:  # a constant lr: this run's ppo.learning_rate applies
            group["lr"] = float(cfg.ppo.learning_rate)
        start_it = int(ckpt["iteration"]) + 1
        print(f"[stage3] resumed {cfg.resume} at iteration {start_it}")
    gen = torch.Generator(device=device).manual_seed(cfg.seed + start_it)
    if ckpt is not None:  # the random streams continue where the checkpoint's run left them
        restore_rng_state(ckpt.get("rng_state"), cfg.seed, int(ckpt["iteration"]), env.generator, gen)
    horizon = cfg.ppo.num_steps_per_env
    state = {"obs": env.get_observations(), "ep_return": torch.zeros(env.num_envs, device=device)}
    print(f"[stage3] task={cfg.task} envs={env.num_envs} rooms={env.command.pools.num_scenes} ({env_cfg.split}) "
          f"context={list(schema.names)} text={env_cfg.text} kl_coef={cfg.ppo.kl_coef} "
          f"prior_context={cfg.ppo.prior_context} run_dir={run_dir}")  # fmt: skip

    def collect() -> tuple[dict, float]:
        """One rollout of ``horizon`` steps into ``alg.storage``; (per-term log means, seconds)."""
        start, logs = time.time(), {}
        obs, ep_return = state["obs"], state["ep_return"]
        done_sum, done_count = torch.zeros((), device=device), torch.zeros((), device=device)
        for _ in range(horizon):
            actions = alg.act(obs, gen)
            obs, reward, dones, extras = env.step(actions)
            alg.process_env_step(reward, dones, extras["time_outs"])
            ep_return += reward
            done_sum += (ep_return * dones).sum()
            done_count += dones.sum()
            ep_return = torch.where(dones, 0.0, ep_return)
            for k, v in extras["log"].items():  # summed on the device: one host read per iteration
                logs[k] = logs.get(k, 0.0) + torch.as_tensor(v, device=device) / horizon
        state.update(obs=obs, ep_return=ep_return)
        logs = {k: float(v) for k, v in logs.items()}
        if int(done_count):
            logs["episode_return"] = float(done_sum / done_count)
        return logs, time.time() - start

    def checkpoint(it: int) -> Path:
        return save(run_dir / f"model_{it}.pt", alg, ckpt2, env.obs_schema, cfg.task, prompts, run_config, it,
                    unseen_objects=unseen, rng=rng_state(env.generator, gen))  # fmt: skip

    with RunDirLock(run_dir), GracefulInterrupt() as stop:
        if ckpt is None:  # again under the lock: a run started beside this one may have written since
            refuse_existing_run(run_dir)
        else:
            refuse_resume_overwrite(run_dir, cfg.resume, ckpt["iteration"])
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
                    alg.compute_returns(state["obs"])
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
         iteration: int, unseen_objects: list[str] | tuple[str, ...] = (), rng: dict | None = None) -> Path:  # fmt: skip
    """The Stage-III checkpoint (weights-only loadable): π_φ, critic, optimizer + the frozen Stage-II parts and
    what Stage II trained on (``trained_modalities`` / ``trained_objects``: the masking is rebuilt from them),
    ``unseen_objects`` accepted by ``allow_unseen_objects``; ``SkillTokenPolicy.from_checkpoint`` rebuilds the
    policy from it alone."""
    stage2 = {k: ckpt2[k] for k in STAGE2_KEYS}  # the frozen parts, in the current schema layout (the prior's)
    stage2.update(prior_state_dict=alg.prior.state_dict(), context_schema=alg.prior.schema.to_dict())
    modalities, objects = trained_record(ckpt2, str(run_config.get("prior_checkpoint")))
    state = {**alg.state_dict(), **stage2, "obs_schema": obs_schema, "task": task, "prompts": prompts,
             "trained_modalities": modalities, "trained_objects": objects, "unseen_objects": list(unseen_objects),
             "stage2_checkpoint": str(upgrade_stage3_config(run_config).get("prior_checkpoint"))}  # fmt: skip
    if rng is not None:  # the random streams, continued by a resume (``rng_state``)
        state["rng_state"] = rng
    return save_checkpoint(path, state, run_config, CHECKPOINT_KIND, iteration)


# ------------------------------------------------------------------------------------------- evaluate
def report_paths(output: str | None, default: Path) -> tuple[Path, Path]:
    """(JSON, markdown) paths of the eval report: ``output=x.md`` names the table (the JSON goes to x.json),
    any other ``output=`` the JSON (the table goes beside it with .md); never one file for both."""
    out = Path(output) if output else default
    return (out.with_suffix(".json"), out) if out.suffix == ".md" else (out, out.with_suffix(".md"))


def refuse_foreign_outputs(json_path: Path, md_path: Path, video_path: Path | None) -> None:
    """Before the rollout: ``OutputExists`` if a report path holds a file this command did not write (a
    checkpoint, a corpus file, someone's notes); ``WriteFailed`` if its directory cannot take files."""
    from chip.utils.checkpoint import VIDEO_KIND

    refuse_to_replace(json_path, REPORT_KIND, "output", legacy_keys=("task", "split", "summary", "episodes"))
    if md_path.exists() and not (md_path.is_file() and md_path.read_text(errors="replace").startswith(MD_MARKER)):
        raise OutputExists(f"output {md_path} exists and is not a table this command wrote (its first line is not "
                           f"{MD_MARKER}); refusing to replace it: pass another output= or delete it first")  # fmt: skip
    if video_path is not None:
        refuse_to_replace(video_path, VIDEO_KIND, "video_path")
    for d in {json_path.parent, md_path.parent}:
        check_writable_dir(d, "eval output directory")


def evaluate(cfg: DictConfig) -> dict:
    """Roll out π_φ (or, with ``prior_checkpoint=`` only, the Stage-II prior) on ``cfg.task`` in the rooms of ``cfg.split``."""
    validate_stage3_eval_config(cfg)
    task_class(cfg.task)  # an unknown task: one line naming the registered ones
    device = resolve_device(cfg.device)
    knobs = dict(temperature=cfg.temperature, guidance_weight=float(cfg.get("guidance_weight", 0.0)))
    if cfg.checkpoint:
        ckpt = load_checkpoint(_path(cfg.checkpoint), CHECKPOINT_KIND, map_location=device)
        policy = SkillTokenPolicy.from_state(ckpt, device, str(cfg.checkpoint), **knobs)  # untrained: masked
        label = f"CHIP (post-trained on {ckpt['task']})"
        saved = upgrade_stage3_config(ckpt["config"])
        env_node = dict(saved.get("env", {}))
        task_node = dict(saved.get("task_cfg") or {}) if ckpt["task"] == cfg.task else {}
        if ckpt["task"] != cfg.task:  # another task's defaults (episode length, rewards, terminations)
            env_node.update(episode_length_s=0.0, rewards={}, terminations={})
        prompts, out_dir = ckpt.get("prompts"), Path(cfg.checkpoint).resolve().parent
    else:
        ckpt = load_checkpoint(_path(cfg.prior_checkpoint), STAGE2_KIND, map_location=device)
        policy = SkillTokenPolicy.from_state(ckpt, device, str(cfg.prior_checkpoint), **knobs)
        label = "Pretrained prior only"
        env_node, task_node, prompts = {}, {}, None
        out_dir = Path(cfg.prior_checkpoint).resolve().parent
    task_node.update(OmegaConf.to_container(cfg.task_cfg) if cfg.get("task_cfg") else {})
    task_cfg = typed_task_config(cfg.task, task_node)
    schema = policy.schema
    source = str(cfg.checkpoint or cfg.prior_checkpoint)
    check_modalities(ckpt, schema, task_cfg, source)  # the same masking as ``policy.masked``, said in one line
    env_cfg = env_config(env_node)
    env_cfg.split, env_cfg.scenes = cfg.split, list(cfg.scenes) if cfg.scenes else None
    unseen = unseen_objects(cfg.task, env_cfg.objects, ckpt, source)  # eval measures them: said, reported
    if unseen:
        print(f"[stage3] warning: eval samples objects {unseen} that the Stage-II prior never saw")
    trained_text = "text" not in policy.masked
    if cfg.checkpoint and cfg.text is None:  # as trained: the checkpoint's prompts, if any
        env_cfg.text = prompts is not None and task_class(cfg.task).uses_objects
    else:
        env_cfg.text = text_enabled(cfg.task, cfg.text, schema, trained_text)
    if env_cfg.text and prompts is None:
        prompts = task_prompts(env_cfg, schema)
    if not env_cfg.text:
        prompts = None
    json_path, md_path = report_paths(cfg.output, out_dir / f"eval_stage3_{cfg.task}_{cfg.split}.json")
    video_path = (Path(cfg.video_path) if cfg.video_path else json_path.with_suffix(".mp4")) if cfg.video else None
    refuse_foreign_outputs(json_path, md_path, video_path)  # before minutes of rollout, never after
    rooms = len(env_cfg.scenes) if env_cfg.scenes else (40 if cfg.split == "train" else 10)
    num, protocol = eval_protocol(cfg.num_episodes, rooms, device, bool(cfg.get("full_protocol", False)))
    print(f"[stage3] eval {cfg.task} ({cfg.split}, {rooms} rooms): {protocol}", flush=True)
    env = build_env(cfg.task, task_cfg, env_cfg, policy, prompts, min(cfg.num_envs, num), device, cfg.seed)
    scenes = torch.arange(num, device=device) % env.command.pools.num_scenes
    video = None
    if cfg.video:
        from chip.stages.stage3_video import GoalVideo

        video = GoalVideo(env, 0, cfg.video_width, cfg.video_height)
    t0 = time.time()

    def progress(wave: int, waves: int, done: int) -> None:
        per_wave = (time.time() - t0) / wave
        print(f"[stage3] eval wave {wave}/{waves}: {done}/{scenes.numel()} episodes · {per_wave:.1f} s/wave · "
              f"ETA {format_duration(per_wave * (waves - wave))}", flush=True)

    rows = rollouts(env, policy, scenes, cfg.seed, video, progress)
    per_scene = {}
    for r in rows:
        per_scene.setdefault(r["scene"], []).append(r)
    summary = summarize(rows)
    report = {"kind": REPORT_KIND, "task": cfg.task, "split": cfg.split, "protocol": protocol, "label": label,
              "checkpoint": cfg.checkpoint, "prior_checkpoint": cfg.prior_checkpoint, "device": device, "temperature": cfg.temperature,
              "guidance_weight": knobs["guidance_weight"], "episode_length_s": env.cfg.episode_length_s,
              "masked_modalities": list(policy.masked), "unseen_objects": unseen,
              "summary": summary, "per_scene": {s: summarize(v) for s, v in sorted(per_scene.items())},
              "episodes": rows}  # fmt: skip
    if video is not None:
        saved = video.save(video_path, fps=1.0 / env.dt)
        report["video"] = str(saved) if saved else None
    atomic_write_text(json_path, json.dumps(report, indent=1))
    atomic_write_text(md_path, f"{MD_MARKER}\n{cfg.task}, split={cfg.split}, {summary['episodes']} episodes "
                      f"({protocol}), device={device}\n\n" + markdown_table(task_cfg, summary, label))  # fmt: skip
    print(f"[stage3] {cfg.task} ({cfg.split}): Succ {summary['succ_pct']:.1f}% Dist {summary['dist_m']:.2f} m "
          f"Coll {summary['coll']:.3f} Fail {summary['fail_pct']:.1f}%; written to {json_path} and {md_path}")  # fmt: skip
    return report


__all__ = ["CHECKPOINT_KIND", "REPORT_KIND", "evaluate", "train"]
