"""Wiring of the baselines: ``train`` (``python scripts/train.py stage=baseline method=… task=…``) and
``evaluate`` (``python scripts/eval.py task=… checkpoint=BASELINE.pt``, the Stage-III evaluator and report).

Reused, not repeated: the task env (``chip.envs.tasks``) and Stage III's config helpers, report paths and output
checks (``chip.stages.stage3``); Stage II's teachers, mixed library and layout checks (``chip.stages.stage2``);
the run loop of Stages II and III (``chip.stages.run_loop.RunLoop``: run dir, lock, interrupts, per-iteration
reports, checkpoint cadence; no resume).

One control step of each method:

    tokenhsi     actions = alg.act(obs); obs, r_task, dones, _ = env.step(actions)
                 r = task_weight · r_task + style_weight · Δt · r_style(window of the AMP frames)
    maskedmimic  a_teacher = experts(obs); a = a_teacher w.p. β_k else model.track(obs, future targets)
                 (the teacher's action is the label either way, as Stage II's DAgger)
"""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from chip import repo_path
from chip.baselines import KINDS, LABELS, METHODS, baseline_method
from chip.baselines.config import validate_baseline_config
from chip.context import BPS, ContextSchema
from chip.stages.run_control import announce_setup, format_duration, training_device
from chip.stages.run_loop import RunLoop, choose_run_dir
from chip.utils.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from chip.utils.config import ConfigError, check_choice

CRITIC_GROUPS = ("privileged", "goal", "height")  # Stage III's critic inputs


def train(cfg: DictConfig) -> Path:
    """Train ``cfg.method`` (module docstring); returns the last checkpoint path."""
    check_choice(cfg, "baseline train config", "method", METHODS)
    device = training_device(cfg.device)
    steps = cfg.tokenhsi.ppo.num_steps_per_env if cfg.method == "tokenhsi" else cfg.maskedmimic.num_steps_per_env
    node = cfg.env if cfg.method == "tokenhsi" else cfg.tracking_env
    announce_setup(f"baseline:{cfg.method}", OmegaConf.create({"env": node, "num_envs": cfg.num_envs,
                                                               "device": cfg.device}), device, num_steps_per_env=steps)
    if cfg.num_envs == 0:
        cfg.num_envs = 64 if device == "cpu" else 4096  # announce_setup's auto (it resolved a copy)
    validate_baseline_config(cfg)
    torch.manual_seed(cfg.seed)
    from chip.stages.stage3 import task_cfg_record, typed_task_config

    task_cfg = task_cfg_record(typed_task_config(cfg.task, cfg.get("task_cfg")))
    run_config = {**OmegaConf.to_container(cfg, resolve=True), "task_cfg": task_cfg}  # every field, not ???
    prefix = f"baseline:{cfg.method}"  # no resume (docs/baselines.md): every run starts from scratch
    run_dir = choose_run_dir(cfg.run_dir, None, "baseline", cfg.method, cfg.task)
    loop = RunLoop(prefix, run_dir, run_config, None, None)
    build = train_tokenhsi if cfg.method == "tokenhsi" else train_maskedmimic
    path = build(cfg, device, loop, run_config)
    print(f"[{prefix}] done; checkpoint {path}")
    return path


# ------------------------------------------------------------------------------------------- TokenHSI-style
def train_tokenhsi(cfg, device: str, loop: RunLoop, run_config: dict) -> Path:
    from chip.algorithms.post_training import PostTrainingConfig, TaskCritic, TaskCriticConfig
    from chip.baselines.amp import AMP, AMPConfig, WindowHistory, corpus_windows, sim_frames, style_reward
    from chip.baselines.tokenhsi import TokenPolicy, TokenPolicyConfig, TokenPPO
    from chip.envs.tasks.env import make_task_env
    from chip.motion.library import MotionLibrary
    from chip.stages.stage3 import env_config, typed_task_config

    c = cfg.tokenhsi
    task_cfg = typed_task_config(cfg.task, cfg.get("task_cfg"))
    env_cfg = env_config(cfg.env)
    env_cfg.text = False  # choice: TokenHSI has no language input
    run_config["env"]["text"] = False
    schema, bps = ContextSchema().without("text"), BPS(seed=cfg.seed).to(device)
    pcfg = TokenPolicyConfig(**OmegaConf.to_container(c.policy))
    env = make_task_env(cfg.task, env_cfg, cfg.num_envs, device, cfg.seed, task_cfg, (schema, bps, None), pcfg.history)
    prop_dim = env.obs_schema["proprio"]["size"]
    policy = TokenPolicy(pcfg, prop_dim, schema, deterministic=False).to(device)
    critic = TaskCritic({g: env.obs_schema[g]["size"] for g in CRITIC_GROUPS},
                        TaskCriticConfig(**OmegaConf.to_container(c.critic))).to(device)  # fmt: skip
    alg = TokenPPO(policy, critic, PostTrainingConfig(**OmegaConf.to_container(c.ppo)))
    amp_cfg = AMPConfig(**OmegaConf.to_container(c.amp))
    amp = AMP(amp_cfg, device)
    lib = MotionLibrary(repo_path(cfg.corpus), device, categories=amp_cfg.categories, progress=False, split="train")
    default_q = env.default_joint_pos
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    horizon, w = c.ppo.num_steps_per_env, amp_cfg.window
    history = WindowHistory(sim_frames(env.sim, default_q), w)
    fake = torch.zeros(horizon, env.num_envs, w, history.hist.shape[-1], device=device)  # (T, N, W, F)
    valid = torch.zeros(horizon, env.num_envs, dtype=torch.bool, device=device)
    state = {"obs": env.get_observations(), "ep_return": torch.zeros(env.num_envs, device=device)}
    print(f"[baseline:tokenhsi] task={cfg.task} envs={env.num_envs} rooms={env.command.pools.num_scenes} "
          f"context={list(schema.names)} amp_clips={lib.num_clips} window={w} "
          f"run_dir={loop.run_dir}")  # fmt: skip

    def collect(it: int) -> dict[str, float]:
        logs, obs, ep_return = {}, state["obs"], state["ep_return"]
        done_sum = done_count = style_sum = torch.zeros((), device=device)
        alg.storage_reset()
        for t in range(horizon):
            actions = alg.act(obs, gen)
            obs, r_task, dones, extras = env.step(actions)
            windows = history.push(sim_frames(env.sim, default_q), dones)  # a finished env restarts its window
            r_style = style_reward(amp.disc, windows) * ~dones  # its terminal state was reset: no style term
            reward = amp_cfg.task_weight * r_task + amp_cfg.style_weight * env.dt * r_style
            alg.process_env_step(reward, dones, extras["time_outs"])
            fake[t], valid[t] = windows, ~dones
            style_sum += r_style.mean() / horizon
            ep_return += r_task
            done_sum, done_count = done_sum + (ep_return * dones).sum(), done_count + dones.sum()
            ep_return = torch.where(dones, 0.0, ep_return)
            for k, v in extras["log"].items():
                logs[k] = logs.get(k, 0.0) + torch.as_tensor(v, device=device) / horizon
        state.update(obs=obs, ep_return=ep_return)
        logs = {k: float(v) for k, v in logs.items()}
        logs["style_reward"] = float(style_sum)
        if int(done_count):
            logs["episode_return"] = float(done_sum / done_count)
        return logs

    def update(it: int) -> dict[str, float]:
        alg.compute_returns(state["obs"])
        stats = alg.update()
        real = lambda n: corpus_windows(lib, n, w, env.dt, default_q, gen)  # noqa: E731
        policy_windows = fake[valid] if bool(valid.any()) else fake.flatten(0, 1)
        stats.update(amp.update(policy_windows, real, gen) if amp_cfg.updates else {})
        return stats

    def save(path: Path, it: int) -> Path:
        state_dict = {**alg.state_dict(), **amp.state_dict(), "bps_state_dict": bps.state_dict(),
                      "context_schema": schema.to_dict(), "policy_config": asdict(pcfg), "prop_dim": prop_dim,
                      "obs_schema": env.obs_schema, "task": cfg.task, "method": "tokenhsi"}  # fmt: skip
        return save_checkpoint(path, state_dict, run_config, KINDS["tokenhsi"], it)

    keys = ("episode_return", "style_reward", "surrogate", "value", "disc_accuracy", "env_steps_per_s")
    return loop.learn(cfg.max_iterations, cfg.save_interval, horizon * env.num_envs, collect, update, save,
                      keys=keys)


# ------------------------------------------------------------------------------------------- MaskedMimic-style
def train_maskedmimic(cfg, device: str, loop: RunLoop, run_config: dict) -> Path:
    from dataclasses import replace

    from chip.algorithms.distillation import DistillationBuffer, teacher_forcing_probability
    from chip.baselines.maskedmimic import (
        NUM_BODIES,
        MaskedMimicConfig,
        MaskedMimicModel,
        MaskedMimicModelConfig,
        constraint_available,
        env_schema,
        tracking_future,
    )
    from chip.baselines.masks import MaskPattern, pattern_table, sample_masks
    from chip.context.packing import unpack_context
    from chip.envs.tracking.env import TrackingEnv
    from chip.policies import ExpertMixture
    from chip.stages import stage2

    node = OmegaConf.to_container(cfg.maskedmimic)
    mcfg = MaskedMimicConfig(**{**node, "model": MaskedMimicModelConfig(**node["model"]),
                                "masks": {k: MaskPattern(**v) for k, v in node["masks"].items()}})  # fmt: skip
    teachers = stage2.find_teachers(cfg.experts, cfg.teachers)
    run_config["teachers"] = list(teachers)
    mixture = ExpertMixture.from_dir(stage2.experts_root(cfg.experts), teachers, device)
    lib = stage2.load_mixed_library(cfg.corpus, teachers, device, "train", cfg.heldout_fraction)
    schema = env_schema(bool((lib.clip_text_embedding.norm(dim=-1) > 0).any()))
    bps = BPS(seed=cfg.seed).to(device)
    env = TrackingEnv(stage2.env_config(cfg.tracking_env), lib, num_envs=cfg.num_envs, device=device, seed=cfg.seed,
                      context=(schema, bps, cfg.human_goal_horizon_s), history=1)  # fmt: skip
    stage2.check_teacher_layout(mixture, env)
    obs = env.get_observations()
    prop_dim, nf = obs["proprio"].shape[-1], len(mcfg.future_s)
    model = MaskedMimicModel(replace(mcfg.model, prop_dim=prop_dim), schema, nf).to(device).eval()
    optimizer = torch.optim.AdamW(model.parameters(), lr=mcfg.learning_rate, weight_decay=mcfg.weight_decay)
    probs, keep, keep_prob = pattern_table(mcfg.masks, nf)
    horizon, fut_dim = mcfg.num_steps_per_env, nf * 3 * (1 + NUM_BODIES)
    buffer = DistillationBuffer(horizon, env.num_envs, fut_dim, 1, prop_dim, {m: schema.shape(m) for m in schema.names},
                                len(schema.names), env.num_actions, device)  # fmt: skip
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    state = {"obs": obs}
    print(f"[baseline:maskedmimic] teachers={list(teachers)} clips={lib.num_clips} envs={env.num_envs} "
          f"context={list(schema.names)} future_s={mcfg.future_s} masks={list(mcfg.masks)} "
          f"run_dir={loop.run_dir}")

    def collect(it: int) -> dict[str, float]:
        obs, beta = state["obs"], teacher_forcing_probability(it, mcfg)
        for _ in range(horizon):
            prop = obs["proprio"]
            ctx, avail = unpack_context(obs["context"], schema)
            root, body = tracking_future(env, mcfg.future_s)
            teacher = mixture.act(obs, stage2.teacher_index(mixture, env)).clone()
            category = env.lib.clip_category[env.clip_ids]
            buffer.add(torch.cat((root.flatten(1), body.flatten(1)), -1), prop[:, None], ctx, avail, teacher, category)
            student = model.track(prop, ctx, avail, root, body)
            use_teacher = torch.rand(prop.shape[0], 1, device=device, generator=gen) < beta
            obs = env.step(torch.where(use_teacher, teacher, student))[0]
        state["obs"] = obs
        return {"teacher_forcing_beta": beta}

    def update(it: int) -> dict[str, float]:
        model.train()
        sums, n, counts = {}, 0, torch.zeros(len(probs), device=device)
        for mb in buffer.minibatches(mcfg.minibatch_size, mcfg.num_learning_epochs, gen):
            fut = mb["obs"]
            root, body = fut[:, : 3 * nf].view(-1, nf, 3), fut[:, 3 * nf :].view(-1, nf, 3 * NUM_BODIES)
            ids, visible = sample_masks(fut.shape[0], probs, keep, keep_prob,
                                        constraint_available(mb["avail"], schema, nf), gen)  # fmt: skip
            counts += torch.bincount(ids, minlength=len(probs))
            loss, parts = model.loss(mb["prop_hist"][:, -1], mb["context"], mb["avail"], root, body, visible,
                                     mb["teacher_action"], mcfg.kl_weight, gen)  # fmt: skip
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), mcfg.max_grad_norm)
            optimizer.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
        buffer.clear()
        model.eval()
        stats = {k: float(v) / max(n, 1) for k, v in sums.items()}
        share = (counts / counts.sum().clamp(min=1)).tolist()
        stats.update({f"mask_{name}": s for name, s in zip(mcfg.masks, share, strict=True)})
        return stats

    def save(path: Path, it: int) -> Path:
        state_dict = {"model_state_dict": model.state_dict(), "model_config": asdict(model.cfg),
                      "optimizer_state_dict": optimizer.state_dict(), "bps_state_dict": bps.state_dict(),
                      "context_schema": schema.to_dict(), "future_s": list(mcfg.future_s),
                      "max_speed": mcfg.max_speed, "obs_schema": env.obs_schema, "teachers": list(teachers),
                      "task": cfg.task, "method": "maskedmimic"}  # fmt: skip
        return save_checkpoint(path, state_dict, run_config, KINDS["maskedmimic"], it)

    return loop.learn(cfg.max_iterations, cfg.save_interval, horizon * env.num_envs, collect, update, save,
                      keys=("action_mse", "kl", "teacher_forcing_beta", "env_steps_per_s"))


# ------------------------------------------------------------------------------------------- evaluate
def load_policy(ckpt: dict, method: str, device: str, source: str):
    """(policy with ``act(obs, generator)``, context schema, BPS, s^prop history length) of a baseline checkpoint."""
    from chip.baselines.maskedmimic import MaskedMimicModel, MaskedMimicModelConfig, TaskConstraintPolicy
    from chip.baselines.tokenhsi import TokenPolicy, TokenPolicyConfig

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
        raise CheckpointError(f"{source}: the {method} weights do not fit the model their config describes "
                              f"({str(e).splitlines()[0]})") from e  # fmt: skip


def evaluate(cfg: DictConfig) -> dict:
    """Roll out a baseline checkpoint on ``cfg.task`` in the rooms of ``cfg.split`` with the Stage-III evaluator;
    writes the Stage-III report (JSON + markdown row) labelled with the method."""
    from chip.envs.tasks.env import make_task_env
    from chip.envs.tasks.registry import task_class
    from chip.eval.tasks import evaluate_rooms, write_report
    from chip.stages.stage3 import (
        MD_MARKER,
        REPORT_KIND,
        env_config,
        eval_outputs,
        eval_task_config,
        goal_video,
        saved_task_nodes,
    )
    from chip.stages.stage3_config import validate_stage3_eval_config

    validate_stage3_eval_config(cfg)
    task_class(cfg.task)
    method = baseline_method(repo_path(cfg.checkpoint))
    if method is None:
        raise CheckpointError(f"{cfg.checkpoint} is not a baseline checkpoint (kinds {list(KINDS.values())})")
    device = training_device(cfg.device)
    ckpt = load_checkpoint(repo_path(cfg.checkpoint), KINDS[method], map_location=device)
    policy, schema, bps, history = load_policy(ckpt, method, device, str(cfg.checkpoint))
    saved = ckpt["config"] if method == "tokenhsi" else None
    env_node, task_node = saved_task_nodes(saved, ckpt["task"], cfg.task)
    task_cfg = eval_task_config(cfg, task_node)  # maskedmimic: the task's defaults
    env_cfg = env_config(env_node)
    env_cfg.split, env_cfg.scenes, env_cfg.text = cfg.split, list(cfg.scenes) if cfg.scenes else None, False
    if cfg.text:
        raise ConfigError(f"text=true: the {LABELS[method]} checkpoint reads no text prompts on the tasks")
    out_dir = repo_path(cfg.checkpoint).resolve().parent
    json_path, md_path, video_path = eval_outputs(cfg, out_dir / f"eval_{method}_{cfg.task}_{cfg.split}.json")
    label = f"{LABELS[method]} ({'trained on ' + ckpt['task'] if method == 'tokenhsi' else 'zero-shot'})"
    make_env = lambda n: make_task_env(cfg.task, env_cfg, n, device, cfg.seed, task_cfg,  # noqa: E731
                                       (schema, bps, None), history)  # fmt: skip
    run = evaluate_rooms(cfg, env_cfg, device, make_env, policy, f"{label} on {cfg.task}", "baseline",
                         format_duration, video_path, goal_video(cfg))
    report = {"kind": REPORT_KIND, "task": cfg.task, "split": cfg.split, "protocol": run.protocol,
              "label": label, "method": method, "checkpoint": str(cfg.checkpoint),
              "trained_task": ckpt["task"], "device": device, "seed": int(cfg.seed),
              "command": "python scripts/eval.py " + " ".join(sys.argv[1:]),
              "episode_length_s": run.env.cfg.episode_length_s, "deterministic": True, **run.report}
    write_report(report, json_path, md_path, MD_MARKER, task_cfg, label, "baseline")
    return report
