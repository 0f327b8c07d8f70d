"""Wiring of the baselines: ``train`` (``python scripts/train.py stage=baseline method=… task=…``) and
``evaluate`` (``python scripts/eval.py task=… checkpoint=BASELINE.pt``, the Stage-III evaluator and report).

Reused, not repeated: the task env (``chip.envs.tasks``) and Stage III's config helpers, critic groups, report
paths and output checks (``chip.stages.stage3``); Stage II's teachers, mixed library and layout checks
(``chip.stages.stage2``); the run loop of Stages II and III (``chip.stages.run_loop.RunLoop``: run dir, lock,
interrupts, per-iteration reports, checkpoint cadence; no resume).

One control step of each method (``AMPRollout``, ``MaskedMimicDAgger``):

    tokenhsi     actions = alg.act(obs); obs, r_task, dones, _ = env.step(actions)
                 r = task_weight · r_task + style_weight · Δt · r_style(window of the AMP frames)
    maskedmimic  a_teacher = experts(obs); a = a_teacher w.p. β_k else model.track(obs, future targets)
                 (the teacher's action is the label either way, as Stage II's DAgger)
"""

from __future__ import annotations

import sys
from dataclasses import asdict, replace
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from chip import repo_path
from chip.algorithms.distillation import DistillationBuffer, teacher_forcing_probability
from chip.algorithms.post_training import PostTrainingConfig, TaskCritic, TaskCriticConfig
from chip.baselines import KINDS, LABELS, METHODS, baseline_method
from chip.baselines.amp import AMP, AMPConfig, WindowHistory, corpus_windows, sim_frames, style_reward
from chip.baselines.config import validate_baseline_config
from chip.baselines.maskedmimic import (
    NUM_BODIES,
    MaskedMimicConfig,
    MaskedMimicModel,
    MaskedMimicModelConfig,
    TaskConstraintPolicy,
    constraint_available,
    env_schema,
    tracking_future,
)
from chip.baselines.masks import MaskPattern, pattern_table, sample_masks
from chip.baselines.tokenhsi import TokenPolicy, TokenPolicyConfig, TokenPPO
from chip.context import BPS, ContextSchema
from chip.context.packing import unpack_context
from chip.stages.run_control import announce_setup, format_duration, training_device
from chip.stages.run_loop import RunLoop, choose_run_dir
from chip.utils.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from chip.utils.config import ConfigError, check_choice

TOKENHSI_KEYS = ("episode_return", "style_reward", "surrogate", "value", "disc_accuracy", "env_steps_per_s")
MASKEDMIMIC_KEYS = ("action_mse", "kl", "teacher_forcing_beta", "env_steps_per_s")


def train(cfg: DictConfig) -> Path:
    """Train ``cfg.method`` (module docstring); returns the last checkpoint path."""
    check_choice(cfg, "baseline train config", "method", METHODS)
    device = training_device(cfg.device)
    tokenhsi = cfg.method == "tokenhsi"
    steps = cfg.tokenhsi.ppo.num_steps_per_env if tokenhsi else cfg.maskedmimic.num_steps_per_env
    shown = {"env": cfg.env if tokenhsi else cfg.tracking_env, "num_envs": cfg.num_envs, "device": cfg.device}
    cfg.num_envs = announce_setup(f"baseline:{cfg.method}", OmegaConf.create(shown), device, num_steps_per_env=steps)[0]
    validate_baseline_config(cfg)
    torch.manual_seed(cfg.seed)
    from chip.stages.stage3 import task_cfg_record, typed_task_config

    task_cfg = task_cfg_record(typed_task_config(cfg.task, cfg.get("task_cfg")))
    run_config = {**OmegaConf.to_container(cfg, resolve=True), "task_cfg": task_cfg}  # every field, not ???
    prefix = f"baseline:{cfg.method}"  # no resume (docs/baselines.md): every run starts from scratch
    run_dir = choose_run_dir(cfg.run_dir, None, "baseline", cfg.method, cfg.task)
    loop = RunLoop(prefix, run_dir, run_config, None, None)
    build = train_tokenhsi if tokenhsi else train_maskedmimic
    path = build(cfg, device, loop, run_config)
    print(f"[{prefix}] done; checkpoint {path}")
    return path


# ------------------------------------------------------------------------------------------- shared
def task_env(
    cfg: DictConfig, env_cfg, task_cfg, schema: ContextSchema, bps: BPS, history: int, num_envs: int, device: str
):
    """The env of ``cfg.task`` with a baseline's context (``schema``, ``bps``, no prompts) and s^prop history:
    what TokenHSI-style training and every baseline evaluation act in."""
    from chip.envs.tasks.env import make_task_env

    context = (schema, bps, None)
    return make_task_env(cfg.task, env_cfg, num_envs, device, cfg.seed, task_cfg, context, history)


def saver(method: str, alg, bps: BPS, setup: dict, run_config: dict):
    """``RunLoop``'s ``save(path, it)``: a baseline's checkpoint (kind ``KINDS[method]``, weights-only
    loadable) of ``alg.state_dict()`` (its state dicts, at save time), the BPS, ``setup`` (context schema,
    configs, obs schema, …: what ``load_policy`` rebuilds it from), the task and the method."""

    def save(path: Path, it: int) -> Path:
        state = {**alg.state_dict(), "bps_state_dict": bps.state_dict(), **setup}
        state.update(task=run_config["task"], method=method)
        return save_checkpoint(path, state, run_config, KINDS[method], it)

    return save


# ------------------------------------------------------------------------------------------- TokenHSI-style
class AMPRollout:
    """TokenHSI-style ``collect`` / ``update`` of ``RunLoop``: a rollout of ``horizon`` steps into
    ``alg.storage`` with r = task_weight · r_task + style_weight · Δt · r_style (the AMP windows of the env's
    frames), then PPO and the discriminator on the rollout's windows against the corpus's. Logs: the env's
    per-term means, the style reward and the mean return of the episodes that ended."""

    def __init__(self, env, alg: TokenPPO, amp: AMP, lib, gen: torch.Generator, horizon: int) -> None:
        self.env, self.alg, self.amp, self.lib, self.gen, self.horizon = env, alg, amp, lib, gen, horizon
        self.default_q, w, device = env.default_joint_pos, amp.cfg.window, env.device
        self.history = WindowHistory(sim_frames(env.sim, self.default_q), w)
        frame_dim = self.history.hist.shape[-1]
        self.fake = torch.zeros(horizon, env.num_envs, w, frame_dim, device=device)  # (T, N, W, F)
        self.valid = torch.zeros(horizon, env.num_envs, dtype=torch.bool, device=device)
        self.obs, self.ep_return = env.get_observations(), torch.zeros(env.num_envs, device=device)

    def collect(self, it: int) -> dict[str, float]:
        env, alg, c, device, horizon = self.env, self.alg, self.amp.cfg, self.env.device, self.horizon
        logs, obs, ep_return = {}, self.obs, self.ep_return
        done_sum, done_count, style_sum = (torch.zeros((), device=device) for _ in range(3))  # three tensors
        alg.storage_reset()
        for t in range(horizon):
            actions = alg.act(obs, self.gen)
            obs, r_task, dones, extras = env.step(actions)
            windows = self.history.push(sim_frames(env.sim, self.default_q), dones)  # done: window restarts
            r_style = style_reward(self.amp.disc, windows) * ~dones  # its terminal state was reset: no term
            reward = c.task_weight * r_task + c.style_weight * env.dt * r_style
            alg.process_env_step(reward, dones, extras["time_outs"])
            self.fake[t], self.valid[t] = windows, ~dones
            style_sum += r_style.mean() / horizon
            ep_return += r_task
            done_sum, done_count = done_sum + (ep_return * dones).sum(), done_count + dones.sum()
            ep_return = torch.where(dones, 0.0, ep_return)
            for k, v in extras["log"].items():
                logs[k] = logs.get(k, 0.0) + torch.as_tensor(v, device=device) / horizon
        self.obs, self.ep_return = obs, ep_return
        logs = {k: float(v) for k, v in logs.items()}
        logs["style_reward"] = float(style_sum)
        if int(done_count):
            logs["episode_return"] = float(done_sum / done_count)
        return logs

    def update(self, it: int) -> dict[str, float]:
        self.alg.compute_returns(self.obs)
        stats = self.alg.update()
        w, dt, q = self.amp.cfg.window, self.env.dt, self.default_q
        real = lambda n: corpus_windows(self.lib, n, w, dt, q, self.gen)  # noqa: E731
        policy_windows = self.fake[self.valid] if bool(self.valid.any()) else self.fake.flatten(0, 1)
        stats.update(self.amp.update(policy_windows, real, self.gen) if self.amp.cfg.updates else {})
        return stats

    def state_dict(self) -> dict:
        """PPO's (policy, critic, optimizer) and the discriminator's (weights, optimizer)."""
        return {**self.alg.state_dict(), **self.amp.state_dict()}


def train_tokenhsi(cfg: DictConfig, device: str, loop: RunLoop, run_config: dict) -> Path:
    """TokenHSI-style: the task env without text, ``TokenPolicy`` and Stage III's critic under ``TokenPPO``,
    the AMP discriminator on the corpus's windows (``AMPRollout``)."""
    from chip.motion.library import MotionLibrary
    from chip.stages.stage3 import CRITIC_GROUPS, env_config, typed_task_config

    c = cfg.tokenhsi
    task_cfg, env_cfg = typed_task_config(cfg.task, cfg.get("task_cfg")), env_config(cfg.env)
    env_cfg.text = run_config["env"]["text"] = False  # choice: TokenHSI has no language input
    schema, bps = ContextSchema().without("text"), BPS(seed=cfg.seed).to(device)
    pcfg = TokenPolicyConfig(**OmegaConf.to_container(c.policy))
    env = task_env(cfg, env_cfg, task_cfg, schema, bps, pcfg.history, cfg.num_envs, device)
    prop_dim = env.obs_schema["proprio"]["size"]
    policy = TokenPolicy(pcfg, prop_dim, schema, deterministic=False).to(device)
    critic_cfg = TaskCriticConfig(**OmegaConf.to_container(c.critic))
    critic = TaskCritic({g: env.obs_schema[g]["size"] for g in CRITIC_GROUPS}, critic_cfg).to(device)
    alg = TokenPPO(policy, critic, PostTrainingConfig(**OmegaConf.to_container(c.ppo)))
    amp = AMP(AMPConfig(**OmegaConf.to_container(c.amp)), device)
    lib = MotionLibrary(repo_path(cfg.corpus), device, categories=amp.cfg.categories, progress=False, split="train")
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    rollout = AMPRollout(env, alg, amp, lib, gen, c.ppo.num_steps_per_env)
    print(
        f"[baseline:tokenhsi] task={cfg.task} envs={env.num_envs} rooms={env.command.pools.num_scenes} "
        f"context={list(schema.names)} amp_clips={lib.num_clips} window={amp.cfg.window} "
        f"run_dir={loop.run_dir}"
    )
    setup = {"context_schema": schema.to_dict(), "policy_config": asdict(pcfg), "prop_dim": prop_dim}
    write = saver("tokenhsi", rollout, bps, {**setup, "obs_schema": env.obs_schema}, run_config)
    steps = rollout.horizon * env.num_envs
    return loop.learn(
        cfg.max_iterations, cfg.save_interval, steps, rollout.collect, rollout.update, write, keys=TOKENHSI_KEYS
    )


# ------------------------------------------------------------------------------------------ MaskedMimic-style
def maskedmimic_config(node: DictConfig) -> MaskedMimicConfig:
    """The typed ``maskedmimic`` group (its model config and mask patterns typed too)."""
    c = OmegaConf.to_container(node)
    return MaskedMimicConfig(
        **{
            **c,
            "model": MaskedMimicModelConfig(**c["model"]),
            "masks": {k: MaskPattern(**v) for k, v in c["masks"].items()},
        }
    )


class MaskedMimicDAgger:
    """MaskedMimic-style ``collect`` / ``update`` of ``RunLoop``: Stage II's DAgger into a
    ``DistillationBuffer`` (the teacher acts w.p. β_k, else the tracker ``model.track``; the teacher's action
    is the label), then AdamW steps on the CVAE loss with a mask pattern per sample
    (``chip.baselines.masks``). ``teacher(obs)``: (the teacher's action (N, A), each env's clip category
    (N,)). Logs: the loss parts and each pattern's share."""

    def __init__(self, model: MaskedMimicModel, cfg: MaskedMimicConfig, env, teacher, obs, gen) -> None:
        self.model, self.cfg, self.env, self.teacher, self.obs, self.gen = model, cfg, env, teacher, obs, gen
        nf, schema, self.horizon = len(cfg.future_s), model.env_schema, cfg.num_steps_per_env
        self.optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        self.probs, self.keep, self.keep_prob = pattern_table(cfg.masks, nf)
        shapes, fut_dim = {m: schema.shape(m) for m in schema.names}, nf * 3 * (1 + NUM_BODIES)
        self.buffer = DistillationBuffer(
            self.horizon,
            env.num_envs,
            fut_dim,
            1,
            model.cfg.prop_dim,
            shapes,
            len(schema.names),
            env.num_actions,
            env.device,
        )

    def collect(self, it: int) -> dict[str, float]:
        obs, beta, schema = self.obs, teacher_forcing_probability(it, self.cfg), self.model.env_schema
        for _ in range(self.horizon):
            prop = obs["proprio"]
            ctx, avail = unpack_context(obs["context"], schema)
            root, body = tracking_future(self.env, self.cfg.future_s)
            teacher, category = self.teacher(obs)
            future = torch.cat((root.flatten(1), body.flatten(1)), -1)
            self.buffer.add(future, prop[:, None], ctx, avail, teacher, category)
            student = self.model.track(prop, ctx, avail, root, body)
            use_teacher = torch.rand(prop.shape[0], 1, device=self.env.device, generator=self.gen) < beta
            obs = self.env.step(torch.where(use_teacher, teacher, student))[0]
        self.obs = obs
        return {"teacher_forcing_beta": beta}

    def update(self, it: int) -> dict[str, float]:
        model, c, nf = self.model, self.cfg, len(self.cfg.future_s)
        model.train()
        sums, n, counts = {}, 0, torch.zeros(len(self.probs), device=self.env.device)
        for mb in self.buffer.minibatches(c.minibatch_size, c.num_learning_epochs, self.gen):
            fut = mb["obs"]
            root, body = fut[:, : 3 * nf].view(-1, nf, 3), fut[:, 3 * nf :].view(-1, nf, 3 * NUM_BODIES)
            available = constraint_available(mb["avail"], model.env_schema, nf)
            table = (self.probs, self.keep, self.keep_prob)
            ids, visible = sample_masks(fut.shape[0], *table, available, self.gen)
            counts += torch.bincount(ids, minlength=len(self.probs))
            loss, parts = model.loss(
                mb["prop_hist"][:, -1],
                mb["context"],
                mb["avail"],
                root,
                body,
                visible,
                mb["teacher_action"],
                c.kl_weight,
                self.gen,
            )
            self.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), c.max_grad_norm)
            self.optimizer.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
        self.buffer.clear()
        model.eval()
        stats = {k: float(v) / max(n, 1) for k, v in sums.items()}
        share = (counts / counts.sum().clamp(min=1)).tolist()
        stats.update({f"mask_{name}": s for name, s in zip(c.masks, share, strict=True)})
        return stats

    def state_dict(self) -> dict:
        """The model's weights and config and the optimizer's state."""
        return {
            "model_state_dict": self.model.state_dict(),
            "model_config": asdict(self.model.cfg),
            "optimizer_state_dict": self.optimizer.state_dict(),
        }


def train_maskedmimic(cfg: DictConfig, device: str, loop: RunLoop, run_config: dict) -> Path:
    """MaskedMimic-style: Stage II's experts, mixed library and tracking env, ``MaskedMimicModel`` distilled
    by ``MaskedMimicDAgger``."""
    from chip.envs.tracking.env import TrackingEnv
    from chip.policies import ExpertMixture
    from chip.stages import stage2

    mcfg = maskedmimic_config(cfg.maskedmimic)
    teachers = stage2.find_teachers(cfg.experts, cfg.teachers)
    run_config["teachers"] = list(teachers)
    mixture = ExpertMixture.from_dir(stage2.experts_root(cfg.experts), teachers, device)
    lib = stage2.load_mixed_library(cfg.corpus, teachers, device, "train", cfg.heldout_fraction)
    schema = env_schema(bool((lib.clip_text_embedding.norm(dim=-1) > 0).any()))
    bps = BPS(seed=cfg.seed).to(device)
    context = (schema, bps, cfg.human_goal_horizon_s)
    env_cfg = stage2.env_config(cfg.tracking_env)
    env = TrackingEnv(env_cfg, lib, num_envs=cfg.num_envs, device=device, seed=cfg.seed, context=context, history=1)
    stage2.check_teacher_layout(mixture, env)
    obs = env.get_observations()
    model_cfg = replace(mcfg.model, prop_dim=obs["proprio"].shape[-1])
    model = MaskedMimicModel(model_cfg, schema, len(mcfg.future_s)).to(device).eval()
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    alg = MaskedMimicDAgger(model, mcfg, env, stage2.dagger_teacher(env, mixture), obs, gen)
    print(
        f"[baseline:maskedmimic] teachers={list(teachers)} clips={lib.num_clips} envs={env.num_envs} "
        f"context={list(schema.names)} future_s={mcfg.future_s} masks={list(mcfg.masks)} "
        f"run_dir={loop.run_dir}"
    )
    setup = {"context_schema": schema.to_dict(), "future_s": list(mcfg.future_s), "max_speed": mcfg.max_speed}
    write = saver(
        "maskedmimic", alg, bps, {**setup, "obs_schema": env.obs_schema, "teachers": list(teachers)}, run_config
    )
    steps = alg.horizon * env.num_envs
    return loop.learn(
        cfg.max_iterations, cfg.save_interval, steps, alg.collect, alg.update, write, keys=MASKEDMIMIC_KEYS
    )


# ------------------------------------------------------------------------------------------- evaluate
def load_policy(ckpt: dict, method: str, device: str, source: str):
    """(policy with ``act(obs, generator)``, context schema, BPS, s^prop history length) of a baseline
    checkpoint."""
    schema = ContextSchema.from_dict(ckpt["context_schema"])
    bps = BPS(n_points=schema.dim("bps")).to(device)
    bps.load_state_dict(ckpt["bps_state_dict"])
    try:
        if method == "tokenhsi":
            pcfg = TokenPolicyConfig(**ckpt["policy_config"])
            policy = TokenPolicy(pcfg, int(ckpt["prop_dim"]), schema, deterministic=True).to(device)
            policy.load_state_dict(ckpt["policy_state_dict"])
            return policy.eval(), schema, bps, pcfg.history
        mcfg = MaskedMimicModelConfig(**ckpt["model_config"])
        model = MaskedMimicModel(mcfg, schema, len(ckpt["future_s"])).to(device)
        model.load_state_dict(ckpt["model_state_dict"])
        return TaskConstraintPolicy(model, ckpt["future_s"], ckpt["max_speed"]), schema, bps, 1
    except (RuntimeError, TypeError, KeyError) as e:
        raise CheckpointError(
            f"{source}: the {method} weights do not fit the model their config describes ({str(e).splitlines()[0]})"
        ) from e


def eval_env_config(cfg: DictConfig, ckpt: dict, method: str):
    """(task config, env config) of the evaluated task: a TokenHSI-style run's saved env and, on the task it
    was trained on, its task_cfg (MaskedMimic-style: the task's defaults), in the rooms of ``cfg.split``, no
    text."""
    from chip.stages.stage3 import env_config, eval_task_config, saved_task_nodes

    saved = ckpt["config"] if method == "tokenhsi" else None
    env_node, task_node = saved_task_nodes(saved, ckpt["task"], cfg.task)
    task_cfg = eval_task_config(cfg, task_node)  # maskedmimic: the task's defaults
    env_cfg = env_config(env_node)
    env_cfg.split, env_cfg.scenes, env_cfg.text = cfg.split, list(cfg.scenes) if cfg.scenes else None, False
    if cfg.text:
        raise ConfigError(f"text=true: the {LABELS[method]} checkpoint reads no text prompts on the tasks")
    return task_cfg, env_cfg


def eval_report(cfg: DictConfig, method: str, ckpt: dict, label: str, device: str, run) -> dict:
    """The Stage-III report of a baseline's ``run`` (``evaluate_rooms``) with its method, trained task and
    command."""
    from chip.stages.stage3 import REPORT_KIND

    return {
        "kind": REPORT_KIND,
        "task": cfg.task,
        "split": cfg.split,
        "protocol": run.protocol,
        "label": label,
        "method": method,
        "checkpoint": str(cfg.checkpoint),
        "trained_task": ckpt["task"],
        "device": device,
        "seed": int(cfg.seed),
        "command": "python scripts/eval.py " + " ".join(sys.argv[1:]),
        "episode_length_s": run.env.cfg.episode_length_s,
        "deterministic": True,
        **run.report,
    }


def evaluate(cfg: DictConfig) -> dict:
    """Roll out a baseline checkpoint on ``cfg.task`` in the rooms of ``cfg.split`` with the Stage-III
    evaluator; writes the Stage-III report (JSON + markdown row) labelled with the method."""
    from chip.envs.tasks.registry import task_class
    from chip.eval.tasks import evaluate_rooms, write_report
    from chip.stages.stage3 import MD_MARKER, eval_outputs, goal_video
    from chip.stages.stage3_config import validate_stage3_eval_config

    validate_stage3_eval_config(cfg)
    task_class(cfg.task)
    method = baseline_method(repo_path(cfg.checkpoint))
    if method is None:
        raise CheckpointError(f"{cfg.checkpoint} is not a baseline checkpoint (kinds {list(KINDS.values())})")
    device = training_device(cfg.device)
    ckpt = load_checkpoint(repo_path(cfg.checkpoint), KINDS[method], map_location=device)
    policy, schema, bps, history = load_policy(ckpt, method, device, str(cfg.checkpoint))
    task_cfg, env_cfg = eval_env_config(cfg, ckpt, method)
    out_dir = repo_path(cfg.checkpoint).resolve().parent
    json_path, md_path, video_path = eval_outputs(cfg, out_dir / f"eval_{method}_{cfg.task}_{cfg.split}.json")
    label = f"{LABELS[method]} ({'trained on ' + ckpt['task'] if method == 'tokenhsi' else 'zero-shot'})"
    make_env = lambda n: task_env(cfg, env_cfg, task_cfg, schema, bps, history, n, device)  # noqa: E731
    run = evaluate_rooms(
        cfg,
        env_cfg,
        device,
        make_env,
        policy,
        f"{label} on {cfg.task}",
        "baseline",
        format_duration,
        video_path,
        goal_video(cfg),
    )
    report = eval_report(cfg, method, ckpt, label, device, run)
    write_report(report, json_path, md_path, MD_MARKER, task_cfg, label, "baseline")
    return report
