"""Stage III: post-train the Stage-II prior on a task with prior-regularised PPO (paper Sec. 3.5), and evaluate.

Wiring only: the Stage-II parts (``chip.policies.skill``), the registered task's env (``chip.envs.tasks``), one
``SkillTokenPolicy`` (token head π_φ + frozen decoder), ``chip.algorithms.post_training``, the checkpoint, then
``evaluate`` (the loop and the paper's Succ / Dist / Coll / Fail: ``chip.eval.tasks``; the report files here). Choices
are listed in docs/stage3.md.

One control step, training and evaluation alike (the env provides the context tokens and the s^prop history as
its observation groups ``context`` and ``proprio_history``):

    actions = alg.act(obs)            # eval: policy.act(obs)
    obs, reward, dones, extras = env.step(actions)
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from chip import repo_path
from chip.algorithms.post_training import PostTraining, PostTrainingConfig, TaskCritic, TaskCriticConfig
from chip.envs.tasks.config import TaskEnvConfig
from chip.envs.tasks.context import prompt_embeddings
from chip.envs.tasks.env import make_task_env
from chip.envs.tasks.registry import TaskConfig, task_class, task_config
from chip.eval.tasks import evaluate_rooms, write_report
from chip.policies.skill import load_stage2_models, trained_record, untrained_modalities
from chip.policies.skill_token import SkillTokenPolicy, load_token_head
from chip.stages.run_control import announce_setup, format_duration, training_device
from chip.stages.run_loop import RunLoop, choose_run_dir
from chip.stages.stage3_config import (
    validate_stage3_config,
    validate_stage3_eval_config,
)
from chip.utils.checkpoint import (
    CheckpointError,
    OutputExists,
    check_optimizer_state,
    check_writable_dir,
    load_checkpoint,
    refuse_existing_run,
    refuse_to_replace,
    require_state_dicts,
    restore_rng_state,
    rng_state,
    save_checkpoint,
    weights_mismatch,
)
from chip.utils.config import ConfigError, typed_config
from chip.utils.kinds import STAGE2_KIND, STAGE3_EVAL_KIND, STAGE3_KIND

CHECKPOINT_KIND = STAGE3_KIND
REPORT_KIND = STAGE3_EVAL_KIND  # the ``kind`` of the eval's JSON report (``refuse_to_replace`` recognises it)
MD_MARKER = f"<!-- {REPORT_KIND} -->"  # first line of the eval's markdown table (its own file, never the JSON)
STAGE2_KEYS = (
    "student_state_dict",
    "student_config",
    "prior_state_dict",
    "prior_config",
    "bps_state_dict",
    "context_schema",
)


# ------------------------------------------------------------------------------------------- Stage II + env
CRITIC_GROUPS = ("privileged", "goal", "height")  # the task critic's observation groups (docs/stage3.md)


def env_config(node) -> TaskEnvConfig:
    return typed_config(TaskEnvConfig, node)


def build_env(
    task: str,
    task_cfg: TaskConfig,
    env_cfg: TaskEnvConfig,
    policy: SkillTokenPolicy,
    prompts,
    num_envs: int,
    device: str,
    seed: int,
):
    """The task env with the observation groups ``policy`` reads (its context schema, BPS and history length)."""
    env = make_task_env(
        task, env_cfg, num_envs, device, seed, task_cfg, (policy.schema, policy.bps, prompts), policy.history
    )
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
        raise ConfigError(
            f"task_cfg.required_modalities: the Stage-II prior of {source} never trained {bad} "
            f"(trained_modalities {trained_record(ckpt2, source)[0]}); distil with the experts that "
            "provide them, or drop them from task_cfg.required_modalities"
        )
    if untrained:
        print(
            f"[stage3] modalities {list(untrained)} have no Stage-II sample in {source}: masked (δ = 0) for the "
            "policy, the CFG reference and the KL"
        )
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
        raise ConfigError(
            f"env.objects: the Stage-II prior of {source} never saw objects {unseen} (trained_objects "
            f"{trained_record(ckpt2, source)[1]}); pass env.objects=[...] without them, or "
            "allow_unseen_objects=true"
        )
    if unseen:
        print(
            f"[stage3] warning: allow_unseen_objects=true: task {task} samples objects {unseen} that the Stage-II "
            "prior never saw (recorded as unseen_objects in the run config and checkpoint)"
        )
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
    """The task's typed config with the ``task_cfg`` overrides (unset ``???`` fields: the defaults); a bad
    field is one ``ConfigError`` line."""
    try:
        return task_config(task, OmegaConf.to_container(overrides) if isinstance(overrides, DictConfig) else overrides)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def task_cfg_record(task_cfg: TaskConfig) -> dict:
    """The run config's ``task_cfg``: every field of the typed config (what an eval of the run reads)."""
    return OmegaConf.to_container(OmegaConf.structured(task_cfg))


def resumed_stage2_source(ckpt: dict, cfg) -> str | None:
    """The Stage-II checkpoint a resumed Stage-III run was post-trained from (its parts are carried by ``ckpt``):
    kept in the run config and every new checkpoint. A different ``prior_checkpoint=`` is not used; said."""
    came_from = ckpt.get("stage2_checkpoint")
    if came_from in (None, "None"):
        came_from = ckpt.get("config", {}).get("prior_checkpoint")
    if cfg.prior_checkpoint and came_from and str(cfg.prior_checkpoint) != str(came_from):
        print(
            f"[stage3] prior_checkpoint={cfg.prior_checkpoint} is not used by a resume: the Stage-II parts come "
            f"from {cfg.resume} (post-trained from {came_from})"
        )
    return came_from


# ------------------------------------------------------------------------------------------- train
def stage2_parts(cfg: DictConfig, ckpt: dict | None, task_cfg: TaskConfig, run_config: dict, device: str):
    """The Stage-II parts (a Stage-III checkpoint carries them too), what Stage II never trained (said, recorded)
    and the policy: the token head π_φ a copy of the prior, or the checkpoint's post-trained weights. Returns
    (Stage-II checkpoint, policy, prior, env config, unseen objects)."""
    ckpt2 = (
        ckpt if ckpt is not None else load_checkpoint(repo_path(cfg.prior_checkpoint), STAGE2_KIND, map_location=device)
    )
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
    return ckpt2, policy, prior, env_cfg, unseen


class TaskRollout:
    """``collect``: one rollout of ``horizon`` steps into ``alg.storage`` (``alg.act``, ``env.step``,
    ``alg.process_env_step``); its logs: the env's per-term means and the mean return of the episodes that ended."""

    def __init__(self, env, alg: PostTraining, gen: torch.Generator, horizon: int) -> None:
        self.env, self.alg, self.gen, self.horizon = env, alg, gen, horizon
        self.obs, self.ep_return = env.get_observations(), torch.zeros(env.num_envs, device=env.device)

    def collect(self, it: int) -> dict:
        self.alg.storage_reset()  # an interrupted rollout leaves a partial storage behind
        logs, device, ep_return = {}, self.env.device, self.ep_return
        done_sum, done_count = torch.zeros((), device=device), torch.zeros((), device=device)
        for _ in range(self.horizon):
            actions = self.alg.act(self.obs, self.gen)
            self.obs, reward, dones, extras = self.env.step(actions)
            self.alg.process_env_step(reward, dones, extras["time_outs"])
            ep_return += reward
            done_sum += (ep_return * dones).sum()
            done_count += dones.sum()
            ep_return = torch.where(dones, 0.0, ep_return)
            for k, v in extras["log"].items():  # summed on the device: one host read per iteration
                logs[k] = logs.get(k, 0.0) + torch.as_tensor(v, device=device) / self.horizon
        self.ep_return = ep_return
        logs = {k: float(v) for k, v in logs.items()}
        if int(done_count):
            logs["episode_return"] = float(done_sum / done_count)
        return logs

    def update(self, it: int) -> dict:
        self.alg.compute_returns(self.obs)
        return self.alg.update()


REPORT_KEYS = ("episode_return", "surrogate", "value", "kl_prior", "entropy", "env_steps_per_s")


def train(cfg: DictConfig) -> Path:
    """Post-train the prior of ``cfg.prior_checkpoint`` on ``cfg.task`` (or continue ``cfg.resume``); returns the last
    checkpoint path. SIGINT/SIGTERM save the last finished iteration and raise ``TrainingInterrupted``."""
    task_cfg, device = typed_task_config(cfg.task, cfg.get("task_cfg")), training_device(cfg.device)
    horizon = cfg.post_training.num_steps_per_env
    cfg.num_envs = announce_setup("stage3", cfg, device, num_steps_per_env=horizon)[0]  # num_envs=0 (auto) resolved
    validate_stage3_config(cfg)
    torch.manual_seed(cfg.seed)
    run_config = {**OmegaConf.to_container(cfg, resolve=True), "task_cfg": task_cfg_record(task_cfg)}
    ckpt = resumed_checkpoint(cfg, device)
    run_dir = choose_run_dir(cfg.run_dir, cfg.resume, "stage3", cfg.task)
    loop = RunLoop("stage3", run_dir, run_config, cfg.resume, ckpt, refuse_existing_run)
    if ckpt is not None:
        run_config["prior_checkpoint"] = resumed_stage2_source(ckpt, cfg)  # the Stage-II checkpoint it came from
    ckpt2, policy, prior, env_cfg, unseen = named_stage2_parts(cfg, ckpt, task_cfg, run_config, device)
    prompts = ckpt.get("prompts") if ckpt is not None and env_cfg.text else task_prompts(env_cfg, policy.schema)
    env = build_env(cfg.task, task_cfg, env_cfg, policy, prompts, cfg.num_envs, device, cfg.seed)
    critic_sizes = {g: env.obs_schema[g]["size"] for g in CRITIC_GROUPS}
    critic = TaskCritic(critic_sizes, TaskCriticConfig(**OmegaConf.to_container(cfg.critic))).to(device)
    alg = PostTraining(prior, critic, PostTrainingConfig(**OmegaConf.to_container(cfg.post_training)), policy)
    gen = torch.Generator(device=device).manual_seed(cfg.seed + loop.start)
    if ckpt is not None:
        resume_training(ckpt, cfg, alg, loop, env.generator, gen)
    rollout = TaskRollout(env, alg, gen, horizon)
    print(
        f"[stage3] task={cfg.task} envs={env.num_envs} rooms={env.command.pools.num_scenes} ({env_cfg.split}) "
        f"context={list(policy.schema.names)} text={env_cfg.text} kl_coef={cfg.post_training.kl_coef} "
        f"prior_context={cfg.post_training.prior_context} run_dir={loop.run_dir}"
    )

    def write(p: Path, it: int) -> Path:
        rng = rng_state(env.generator, gen)
        return save(p, alg, ckpt2, env.obs_schema, cfg.task, prompts, run_config, it, unseen_objects=unseen, rng=rng)

    steps = horizon * env.num_envs
    path = loop.learn(
        cfg.max_iterations, cfg.save_interval, steps, rollout.collect, rollout.update, write, keys=REPORT_KEYS
    )
    print(f"[stage3] done; checkpoint {path}")
    return path


def resumed_checkpoint(cfg: DictConfig, device: str) -> dict | None:
    """The checkpoint of ``cfg.resume`` (None without one), checked before the setup: one line for a critic-less
    or optimizer-less file or one of another task, not a ``KeyError`` after the env is built."""
    if not cfg.resume:
        return None
    ckpt = load_checkpoint(repo_path(cfg.resume), CHECKPOINT_KIND, map_location=device)
    require_state_dicts(ckpt, cfg.resume, ("policy_state_dict", "critic_state_dict", "optimizer_state_dict"))
    if ckpt["task"] != cfg.task:
        raise ConfigError(
            f"task={cfg.task} but {cfg.resume} was post-trained on {ckpt['task']}; pass task={ckpt['task']}"
        )
    return ckpt


def named_stage2_parts(cfg: DictConfig, ckpt: dict | None, task_cfg: TaskConfig, run_config: dict, device: str):
    """``stage2_parts``; a ``CheckpointError`` names the file the parts came from (``cfg.resume`` on a resume, else
    ``cfg.prior_checkpoint``)."""
    try:
        return stage2_parts(cfg, ckpt, task_cfg, run_config, device)
    except CheckpointError as e:
        source = str(cfg.resume if ckpt is not None else cfg.prior_checkpoint)
        if source in str(e):
            raise
        raise CheckpointError(f"checkpoint {source}: {e}") from e


def resume_training(ckpt: dict, cfg: DictConfig, alg: PostTraining, loop: RunLoop, *generators) -> None:
    """Continue ``ckpt``'s run: π_φ, critic and optimizer (a swapped or resized tensor: one line naming the file),
    this run's learning rate, and the random streams where the checkpoint's run left them."""
    try:
        alg.load_state_dict(ckpt)
    except (RuntimeError, ValueError) as e:
        raise weights_mismatch(cfg.resume, e) from e
    check_optimizer_state(alg.optimizer, cfg.resume)
    loop.resumed(alg.optimizer, cfg.post_training.learning_rate)
    restore_rng_state(ckpt.get("rng_state"), cfg.seed, int(ckpt["iteration"]), *generators)


def save(
    path: Path,
    alg: PostTraining,
    ckpt2: dict,
    obs_schema: dict,
    task: str,
    prompts,
    run_config: dict,
    iteration: int,
    unseen_objects: list[str] | tuple[str, ...] = (),
    rng: dict | None = None,
) -> Path:
    """The Stage-III checkpoint (weights-only loadable): π_φ, critic, optimizer + the frozen Stage-II parts and
    what Stage II trained on (``trained_modalities`` / ``trained_objects``: the masking is rebuilt from them),
    ``unseen_objects`` accepted by ``allow_unseen_objects``; ``SkillTokenPolicy.from_checkpoint`` rebuilds the
    policy from it alone."""
    stage2 = {k: ckpt2[k] for k in STAGE2_KEYS}  # the frozen parts, in the current schema layout (the prior's)
    stage2.update(prior_state_dict=alg.prior.state_dict(), context_schema=alg.prior.schema.to_dict())
    modalities, objects = trained_record(ckpt2, str(run_config.get("prior_checkpoint")))
    state = {
        **alg.state_dict(),
        **stage2,
        "obs_schema": obs_schema,
        "task": task,
        "prompts": prompts,
        "trained_modalities": modalities,
        "trained_objects": objects,
        "unseen_objects": list(unseen_objects),
        "stage2_checkpoint": str(run_config.get("prior_checkpoint")),
    }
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

    refuse_to_replace(json_path, REPORT_KIND, "output")
    if md_path.exists() and not (md_path.is_file() and md_path.read_text(errors="replace").startswith(MD_MARKER)):
        raise OutputExists(
            f"output {md_path} exists and is not a table this command wrote (its first line is not "
            f"{MD_MARKER}); refusing to replace it: pass another output= or delete it first"
        )
    if video_path is not None:
        refuse_to_replace(video_path, VIDEO_KIND, "video_path")
    for d in {json_path.parent, md_path.parent}:
        check_writable_dir(d, "eval output directory")


def evaluated_policy(cfg: DictConfig, device: str) -> tuple[dict, SkillTokenPolicy, str]:
    """(checkpoint, policy, label) of ``checkpoint=`` (π_φ) or, without one, ``prior_checkpoint=`` (the
    prior); the modalities Stage II never trained are masked."""
    path, kind = (cfg.checkpoint, CHECKPOINT_KIND) if cfg.checkpoint else (cfg.prior_checkpoint, STAGE2_KIND)
    ckpt = load_checkpoint(repo_path(path), kind, map_location=device)
    policy = SkillTokenPolicy.from_state(
        ckpt, device, str(path), temperature=cfg.temperature, guidance_weight=float(cfg.get("guidance_weight", 0.0))
    )
    label = f"CHIP (post-trained on {ckpt['task']})" if cfg.checkpoint else "Pretrained prior only"
    return ckpt, policy, label


def saved_task_nodes(saved: dict | None, trained_task: str | None, task: str) -> tuple[dict, dict]:
    """(env node, task_cfg node) of a checkpoint's run config ``saved`` (None: the task's defaults): its
    env, and its task_cfg where it was trained on ``task``; else ``task``'s episode length, rewards and
    terminations."""
    if saved is None:
        return {}, {}
    env_node = dict(saved.get("env", {}))
    if trained_task != task:
        env_node.update(episode_length_s=0.0, rewards={}, terminations={})
        return env_node, {}
    return env_node, dict(saved.get("task_cfg") or {})


def eval_task_config(cfg: DictConfig, saved_task_cfg: dict) -> TaskConfig:
    """The evaluated task's typed config: defaults < the checkpoint's ``saved_task_cfg`` < ``task_cfg.x=``."""
    return typed_task_config(cfg.task, OmegaConf.merge(saved_task_cfg, cfg.get("task_cfg") or {}))


def eval_text(cfg: DictConfig, env_cfg: TaskEnvConfig, policy: SkillTokenPolicy, prompts):
    """``env_cfg.text`` (with ``checkpoint=`` and ``text=null``: as trained) and its prompts (or None)."""
    if cfg.checkpoint and cfg.text is None:
        env_cfg.text = prompts is not None and task_class(cfg.task).uses_objects
    else:
        env_cfg.text = text_enabled(cfg.task, cfg.text, policy.schema, "text" not in policy.masked)
    if env_cfg.text and prompts is None:
        prompts = task_prompts(env_cfg, policy.schema)
    return prompts if env_cfg.text else None


def eval_outputs(cfg: DictConfig, default: Path) -> tuple[Path, Path, Path | None]:
    """(JSON, markdown, video or None) paths of an eval, refused before the rollout
    (``refuse_foreign_outputs``)."""
    json_path, md_path = report_paths(cfg.output, default)
    video_path = None
    if cfg.video:
        video_path = Path(cfg.video_path) if cfg.video_path else json_path.with_suffix(".mp4")
    refuse_foreign_outputs(json_path, md_path, video_path)  # before minutes of rollout, never after
    return json_path, md_path, video_path


def goal_video(cfg: DictConfig):
    """``make_video(env)`` of ``chip.eval.tasks.evaluate_rooms`` with ``video=true`` (world 0), else None."""
    if not cfg.video:
        return None
    from chip.stages.stage3_video import GoalVideo

    return lambda env: GoalVideo(env, 0, cfg.video_width, cfg.video_height)


def eval_report(cfg: DictConfig, run, label: str, device: str, policy: SkillTokenPolicy, unseen: list) -> dict:
    """The evaluation's JSON: what was evaluated and how (task, split, seed, protocol, policy), then the results."""
    return {
        "kind": REPORT_KIND,
        "task": cfg.task,
        "split": cfg.split,
        "seed": cfg.seed,
        "protocol": run.protocol,
        "label": label,
        "checkpoint": cfg.checkpoint,
        "prior_checkpoint": cfg.prior_checkpoint,
        "device": device,
        "temperature": cfg.temperature,
        "guidance_weight": policy.guidance_weight,
        "episode_length_s": run.env.cfg.episode_length_s,
        "masked_modalities": list(policy.masked),
        "unseen_objects": unseen,
        **run.report,
    }


def evaluate(cfg: DictConfig) -> dict:
    """Roll out π_φ (or, with ``prior_checkpoint=`` only, the Stage-II prior) on ``cfg.task`` in the rooms of
    ``cfg.split``."""
    validate_stage3_eval_config(cfg)
    task_class(cfg.task)  # an unknown task: one line naming the registered ones
    device = training_device(cfg.device)
    ckpt, policy, label = evaluated_policy(cfg, device)
    saved = ckpt["config"] if cfg.checkpoint else None
    env_node, task_node = saved_task_nodes(saved, ckpt.get("task"), cfg.task)
    task_cfg, source = eval_task_config(cfg, task_node), str(cfg.checkpoint or cfg.prior_checkpoint)
    check_modalities(ckpt, policy.schema, task_cfg, source)  # ``policy.masked``, said in one line
    env_cfg = env_config(env_node)
    env_cfg.split, env_cfg.scenes = cfg.split, list(cfg.scenes) if cfg.scenes else None
    unseen = unseen_objects(cfg.task, env_cfg.objects, ckpt, source)  # eval measures them: said, reported
    if unseen:
        print(f"[stage3] warning: eval samples objects {unseen} that the Stage-II prior never saw")
    prompts = eval_text(cfg, env_cfg, policy, ckpt.get("prompts") if cfg.checkpoint else None)
    out_dir = Path(source).resolve().parent
    json_path, md_path, video_path = eval_outputs(cfg, out_dir / f"eval_stage3_{cfg.task}_{cfg.split}.json")

    def make_env(n: int):
        return build_env(cfg.task, task_cfg, env_cfg, policy, prompts, n, device, cfg.seed)

    run = evaluate_rooms(
        cfg, env_cfg, device, make_env, policy, cfg.task, "stage3", format_duration, video_path, goal_video(cfg)
    )
    report = eval_report(cfg, run, label, device, policy, unseen)
    write_report(report, json_path, md_path, MD_MARKER, task_cfg, label, "stage3")
    return report


__all__ = ["CHECKPOINT_KIND", "REPORT_KIND", "evaluate", "train"]
