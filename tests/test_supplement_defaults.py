"""The supplement's hyperparameters (paper appendix, tables ``tab:supp_*`` and the text around them) against the
defaults a user gets (issue 30 §2).

``PAPER``: one row per value — where it lives, the paper's value, where the paper states it, and how the code's
default is read: from the Hydra config the CLIs compose (``chip.stages.cli.compose``, as ``scripts/train.py`` /
``scripts/eval.py`` do), from the objects the stages build out of it (rsl-rl runner dict, models, optimizers), or
from the function that applies it; never from a re-typed constant. ``DEVIATIONS``: the rows where the code
deliberately differs, each with the code's exact value and the heading of ``docs/defaults.md`` that explains it,
so an undocumented change in either direction fails. Runs in seconds on the CPU (no sim, no env).
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import io
import math
from collections.abc import Callable
from functools import cache
from types import SimpleNamespace
from typing import Any, NamedTuple

import pytest
import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from chip import REPO_ROOT

DOC = "docs/defaults.md"


# ------------------------------------------------------------------------------------------- readers
@cache
def composed(name: str, *overrides: str) -> DictConfig:
    """The config ``python scripts/{train,eval}.py`` composes for ``name`` (read-only: readers must not mutate)."""
    from chip.stages.cli import compose
    from chip.stages.config import register_configs
    from chip.stages.stage3_config import register_stage3_configs

    register_configs()
    register_stage3_configs()
    cfg = compose(name, list(overrides))
    OmegaConf.set_readonly(cfg, True)
    return cfg


def auto_num_envs(name: str) -> int:
    """``num_envs`` after ``announce_setup`` resolved the default (0 = auto) for a CUDA device."""
    from chip.stages.run_control import announce_setup

    cfg = OmegaConf.create(OmegaConf.to_container(composed(name)))
    with contextlib.redirect_stdout(io.StringIO()):
        return announce_setup("test", cfg, "cuda", num_steps_per_env=1)[0]


def mlp_layout(mlp: nn.Module) -> tuple[list[int], str, str]:
    """(hidden widths, hidden activation, output activation or 'linear') of a Sequential MLP."""
    mods = list(mlp)
    widths = [m.out_features for m in mods if isinstance(m, nn.Linear)][:-1]
    acts = {type(m).__name__.lower() for m in mods[:-1] if not isinstance(m, nn.Linear)}
    last = type(mods[-1]).__name__.lower()
    return widths, "/".join(sorted(acts)), "linear" if last == "linear" else last


@cache
def stage1() -> SimpleNamespace:
    """Stage I's rsl-rl runner dict of the composed ``train`` config, its actor, critic and ``ChipPPO``."""
    from tensordict import TensorDict

    from chip.stages.stage1 import rsl_rl_config

    cfg, num_envs = composed("train"), auto_num_envs("train")
    runner = rsl_rl_config(OmegaConf.to_object(cfg.ppo), num_envs, cfg.save_interval)
    obs = TensorDict({"o": torch.zeros(2, 5)}, batch_size=[2])
    nets = {}
    for role, out in (("actor", 29), ("critic", 1)):
        spec = dict(runner[role])
        nets[role] = spec.pop("class_name")(obs, {role: ["o"]}, role, out, **spec)
    spec = dict(runner["algorithm"])
    alg = spec.pop("class_name")(nets["actor"], nets["critic"], None, **spec)
    return SimpleNamespace(runner=runner, alg=alg, num_envs=num_envs, **nets)


def stage1_reward(term: str, key: str = "weight") -> float:
    from chip.stages.stage1 import env_config

    t = env_config(composed("train")).rewards[term]
    return t.weight if key == "weight" else t.params[key]


@cache
def stage2_models() -> tuple[nn.Module, nn.Module]:
    """Stage II's student and prior built from the composed ``train_stage2`` config (paper sizes of o^E, s^prop)."""
    from chip.context import ContextSchema
    from chip.stages.stage2 import build_models

    return build_models(composed("train_stage2"), obs_dim=357, prop_dim=96, schema=ContextSchema())


def prior_layer() -> nn.TransformerEncoderLayer:
    return stage2_models()[1].transformer.layers[0]


def stage2_optimizer() -> torch.optim.Optimizer:
    from chip.algorithms.distillation import Distillation

    return Distillation(*stage2_models(), OmegaConf.to_object(composed("train_stage2").distill)).optimizer


@cache
def stage3_critic() -> nn.Module:
    from chip.algorithms.post_training import TaskCritic

    critic = OmegaConf.to_object(composed("train_stage3").critic)
    return TaskCritic({"privileged": 200, "goal": 10, "height": 256}, critic)


def stage3_optimizer() -> torch.optim.Optimizer:
    from chip.algorithms.post_training import PostTraining, TaskCritic, TaskCriticConfig
    from chip.context import ContextSchema
    from chip.models.prior import InteractionPrior, PriorConfig

    tiny = PriorConfig(prop_dim=3, n_codes=4, d_model=8, n_layers=1, n_heads=2, d_ff=8, tokenizer_hidden=8)
    prior = InteractionPrior(tiny, ContextSchema(names=("human_goal",)))
    critic = TaskCritic({"goal": 3}, TaskCriticConfig(8, 1, 2, 8, [8]))
    return PostTraining(prior, critic, OmegaConf.to_object(composed("train_stage3").post_training)).optimizer


def task_env(task: str):
    """The Stage-III env config of ``train.py stage=3 task=TASK``: env defaults + the task's rewards."""
    from chip.envs.tasks.config import resolve
    from chip.stages.stage3 import env_config, typed_task_config

    cfg = composed("train_stage3", f"task={task}")
    return resolve(env_config(cfg.env), typed_task_config(task, cfg.task_cfg))


def task_reward(task: str, term: str) -> float:
    return task_env(task).rewards[term].weight


def task_cfg(task: str):
    from chip.stages.stage3 import typed_task_config

    return typed_task_config(task, composed("train_stage3", f"task={task}").task_cfg)


def obj(module: str, attr: str) -> Any:
    """``module.attr`` (``attr`` may be dotted: ``"BPS.__init__"``)."""
    out = importlib.import_module(module)
    for name in attr.split("."):
        out = getattr(out, name)
    return out


def default_arg(fn: Callable, name: str) -> Any:
    """The default of parameter ``name`` of ``fn`` (a function or a class)."""
    return inspect.signature(fn).parameters[name].default


def schema():
    """The prior's context schema as Stage II builds it (``chip.envs.tracking.context.context_schema``)."""
    return obj("chip.context", "ContextSchema")()


def collision_threshold_n() -> float:
    """The force [N] above which ``TaskCommand.compute_metrics`` counts a collision frame (the eval's Coll.), found
    by bisection on one non-foot body of a stand-in command (plain tensors, no sim)."""
    from chip.envs.tasks.command import TaskCommand
    from chip.envs.tasks.config import TaskEnvConfig

    def collides(force: float) -> bool:
        f = torch.zeros(1, 3, 2)  # (N, L, contact kind); kind 1 = furniture
        f[0, 1, 1] = force
        z = torch.zeros(1)
        cmd = SimpleNamespace(
            env=SimpleNamespace(sim=SimpleNamespace(root_pos=torch.tensor([[0.0, 0.0, 0.8]]), contact_forces=f)),
            cfg=TaskEnvConfig(),
            phase=torch.zeros(1, dtype=torch.long),
            object_pose=lambda: (torch.zeros(1, 3), None),
            nav_goal_xy=lambda obj: torch.ones(1, 2),
            target=torch.ones(1, 3),
            nav_radius=0.15,
            nav_done=torch.zeros(1, dtype=torch.bool),
            hold=torch.zeros(1, dtype=torch.long),
            hold_steps=125,
            nav_prev=z.clone(),
            obj_prev=z.clone(),
            foot=torch.tensor([True, False, False]),
            next_phase=lambda phase, nav_success: phase,
        )
        TaskCommand.compute_metrics(cmd, None)
        return bool(cmd.metrics["collision_frame"][0])

    lo, hi = 0.0, 1000.0
    assert not collides(lo) and collides(hi)
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if collides(mid) else (mid, hi)
    return round(hi, 6)


def episodes_per_room(device: str) -> int:
    from chip.eval.tasks import eval_protocol

    cfg = composed("eval_stage3")
    return eval_protocol(cfg.num_episodes, 7, device, cfg.full_protocol)[0] // 7


# ------------------------------------------------------------------------------------------- the table
class Row(NamedTuple):
    where: str  # the code's field (config name: key) or object
    paper: Any
    source: str  # the supplement's table and line
    read: Callable[[], Any]  # the code's default


S1, S2, S3 = "tab:supp_stage1_hyperparameters", "tab:supp_stage2_hyperparameters", "tab:supp_stage3_hyperparameters"
RW, TASKS = "tab:supp_tracking_rewards", "tab:supp_task_obs_rewards"
POST3 = lambda key: lambda: composed("train_stage3").post_training[key]  # noqa: E731
DIST = lambda key: lambda: composed("train_stage2").distill[key]  # noqa: E731

PAPER: list[Row] = [
    # Stage I: PPO motion imitation (the rsl-rl runner dict / ChipPPO built from the composed `train` config)
    Row(
        "train: ppo -> ChipPPO.optimizer",
        "AdamW",
        f"{S1}: Optimizer AdamW",
        lambda: type(stage1().alg.optimizer).__name__,
    ),
    Row(
        "train: ppo.hidden_dims/activation -> actor MLP",
        ([512, 256, 128], "elu", "tanh"),
        f"{S1}: Tracking actor MLP [512,256,128], ELU, tanh output",
        lambda: mlp_layout(stage1().actor.mlp),
    ),
    Row(
        "train: ppo.hidden_dims/activation -> critic MLP",
        ([512, 256, 128], "elu", "linear"),
        f"{S1}: Tracking critic MLP [512,256,128], ELU, linear value output",
        lambda: mlp_layout(stage1().critic.mlp),
    ),
    Row("train: ppo.learning_rate", 1e-3, f"{S1}: Learning rate 1e-3", lambda: stage1().alg.learning_rate),
    Row("train: ppo.schedule", "adaptive", f"{S1}: Learning-rate schedule Adaptive", lambda: stage1().alg.schedule),
    Row(
        "train: ppo.weight_decay",
        1e-6,
        f"{S1}: Weight decay 1e-6",
        lambda: {g["weight_decay"] for g in stage1().alg.optimizer.param_groups}.pop(),
    ),
    Row("train: ppo.gamma", 0.99, f"{S1}: Discount factor 0.99", lambda: stage1().alg.gamma),
    Row("train: ppo.lam", 0.95, f"{S1}: GAE coefficient 0.95", lambda: stage1().alg.lam),
    Row("train: ppo.clip_param", 0.2, f"{S1}: PPO clipping coefficient 0.2", lambda: stage1().alg.clip_param),
    Row("train: ppo.value_loss_coef", 1.0, f"{S1}: Critic loss coefficient 1.0", lambda: stage1().alg.value_loss_coef),
    Row("train: ppo.entropy_coef", 0.005, f"{S1}: Entropy coefficient 0.005", lambda: stage1().alg.entropy_coef),
    Row(
        "train: ppo.num_steps_per_env",
        24,
        f"{S1}: PPO rollout horizon 24",
        lambda: stage1().runner["num_steps_per_env"],
    ),
    Row(
        "train: ppo.minibatch_size -> num_mini_batches",
        24576,
        f"{S1}: Minibatch size 24,576",
        lambda: stage1().num_envs * stage1().runner["num_steps_per_env"] // stage1().alg.num_mini_batches,
    ),
    Row("train: ppo.num_learning_epochs", 5, f"{S1}: Mini-epochs 5", lambda: stage1().alg.num_learning_epochs),
    Row("train: ppo.max_grad_norm", 1.0, f"{S1}: Gradient clipping 1.0", lambda: stage1().alg.max_grad_norm),
    Row(
        "train: env.terminations (kinematic early termination)",
        True,
        f"{S1}: Kinematic early termination Enabled",
        lambda: all(
            composed("train").env.terminations[k].params.threshold > 0 for k in ("anchor_height", "body_position")
        ),
    ),
    Row(
        "WorldConfig.timestep -> simulation Hz",
        200.0,
        f"{S1}: Simulation / control frequency 200/50 Hz",
        lambda: 1.0 / default_arg(obj("chip.sim.builder", "WorldConfig"), "timestep"),
    ),
    Row(
        "train: env.decimation -> control Hz",
        50.0,
        f"{S1}: Simulation / control frequency 200/50 Hz",
        lambda: (
            1.0 / (composed("train").env.decimation * default_arg(obj("chip.sim.builder", "WorldConfig"), "timestep"))
        ),
    ),
    Row(
        "train_stage3: env.decimation -> control Hz",
        50.0,
        f"{S3}: Control / token frequency 50/50 Hz",
        lambda: (
            1.0
            / (
                composed("train_stage3").env.decimation
                * default_arg(obj("chip.sim.builder", "WorldConfig"), "timestep")
            )
        ),
    ),
    # Stage I reward weights and bandwidths (the composed `train` env.rewards)
    *[
        Row(f"train: env.rewards.{t}.weight", w, f"{RW}: {label} weight {w}", lambda t=t: stage1_reward(t))
        for t, label, w in (
            ("anchor_pos", "Anchor position", 0.5),
            ("anchor_rot", "Anchor orientation", 0.5),
            ("body_pos", "Relative body position", 1.0),
            ("body_rot", "Relative body orientation", 1.0),
            ("body_lin_vel", "Global body linear velocity", 1.0),
            ("body_ang_vel", "Global body angular velocity", 1.0),
            ("object_pos", "Object relative position", 0.5),
            ("object_rot", "Object global orientation", 0.5),
            ("action_rate", "Action rate", -0.1),
            ("joint_limit", "Joint limit", -10.0),
            ("undesired_contacts", "Undesired contacts", -0.1),
        )
    ],
    *[
        Row(
            f"train: env.rewards.{t}.params.sigma", s, f"{RW}: {label} sigma {s}", lambda t=t: stage1_reward(t, "sigma")
        )
        for t, label, s in (
            ("anchor_pos", "Anchor position", 0.30),
            ("anchor_rot", "Anchor orientation", 0.40),
            ("body_pos", "Relative body position", 0.30),
            ("body_rot", "Relative body orientation", 0.40),
            ("body_lin_vel", "Global body linear velocity", 1.00),
            ("body_ang_vel", "Global body angular velocity", 3.14),
            ("object_pos", "Object relative position", 0.30),
            ("object_rot", "Object global orientation", 0.40),
        )
    ],
    Row(
        "train: env.rewards.undesired_contacts.params.threshold",
        1.0,
        "Stage I objective: P_contact, ||F|| > 1 N",
        lambda: stage1_reward("undesired_contacts", "threshold"),
    ),
    Row(
        "g1.TRACKING_BODIES",
        14,
        "Stage I objective: B, the 14 equally weighted tracking bodies",
        lambda: len(obj("chip.robot.g1", "TRACKING_BODIES")),
    ),
    Row(
        "train_stage2: student.action_dim",
        29,
        "Sec. 4 Implementation: G1 with 29 actuated joints",
        lambda: stage2_models()[0].decoder[-1].out_features,
    ),
    # data statistics (the corpus builder's default source weights)
    *[
        Row(
            f"categories.SOURCE_WEIGHTS[{c}]",
            w,
            f"tab:supp_data_statistics: {label} weight {w}",
            lambda cs=cs: sum(obj("chip.motion.categories", "SOURCE_WEIGHTS")[c] for c in cs),
        )
        for c, cs, label, w in (
            ("locomotion", ("locomotion",), "locomotion", 0.05),
            ("box_transport", ("box_transport",), "box transport", 0.05),
            ("scene", ("scene",), "TRUMANS (idle)", 0.45),
            ("objects", ("trashcan", "plasticbox", "largetable", "woodchair"), "OMOMO (subset)", 0.45),
        )
    ],
    Row(
        "categories.EXPERTS",
        {"hsi", "largetable", "locomotion", "plasticbox", "trashcan", "woodchair"},
        "Expert Assignment: trashcan, plasticbox, largetable, woodchair; locomotion + box transport; TRUMANS",
        lambda: set(obj("chip.motion.categories", "EXPERTS")),
    ),
    # Stage II: VQ-VAE student (built by chip.stages.stage2.build_models from the composed `train_stage2` config)
    Row(
        "train_stage2: student.encoder_hidden -> encoder",
        ([1024, 1024, 768, 512], "relu", "linear"),
        f"{S2}: VQ-VAE encoder MLP [1024,1024,768,512]; ReLU",
        lambda: mlp_layout(stage2_models()[0].encoder),
    ),
    Row(
        "train_stage2: student.decoder_hidden -> decoder",
        ([1024, 1024, 768, 512], "relu", "linear"),
        f"{S2}: VQ-VAE decoder MLP [1024,1024,768,512]; ReLU",
        lambda: mlp_layout(stage2_models()[0].decoder),
    ),
    Row(
        "train_stage2: student.n_codes, code_dim -> codebook",
        (1024, 64),
        f"{S2}: Codebook K=1024; 64-D embeddings",
        lambda: tuple(stage2_models()[0].quantizer.codebook.shape),
    ),
    Row(
        "train_stage2: student.beta",
        0.25,
        f"{S2}: Commitment weight 0.25",
        lambda: stage2_models()[0].quantizer.cfg.beta,
    ),
    Row("train_stage2: student.decay", 0.99, f"{S2}: EMA decay 0.99", lambda: stage2_models()[0].quantizer.cfg.decay),
    Row(
        "VQConfig() (EMAQuantizer's default)",
        (1024, 64, 0.99, 0.25),
        f"{S2}: Codebook K=1024, 64-D; commitment 0.25; EMA decay 0.99",
        lambda: (lambda c: (c.n_codes, c.dim, c.decay, c.beta))(obj("chip.models.vq", "VQConfig")()),
    ),
    # Stage II: interaction prior (= Stage III's actor and reference prior, tab. S3 lists the same sizes)
    Row(
        "train_stage2: prior.n_layers",
        4,
        f"{S2}: Prior backbone 4-layer Transformer",
        lambda: len(stage2_models()[1].transformer.layers),
    ),
    Row(
        "train_stage2: prior.d_model",
        512,
        f"{S2}: Prior backbone model dimension 512",
        lambda: prior_layer().self_attn.embed_dim,
    ),
    Row(
        "train_stage2: prior.n_heads",
        8,
        f"{S2}: Prior backbone 8 attention heads",
        lambda: prior_layer().self_attn.num_heads,
    ),
    Row(
        "train_stage2: prior.d_ff", 1536, f"{S2}: Prior FFN dimension 1536", lambda: prior_layer().linear1.out_features
    ),
    Row("InteractionPrior FFN activation", "gelu", f"{S2}: Prior FFN GELU", lambda: prior_layer().activation.__name__),
    Row("train_stage2: prior.dropout", 0.0, f"{S2}: Prior FFN dropout 0", lambda: prior_layer().dropout.p),
    Row(
        "train_stage2: prior.n_codes",
        1024,
        f"{S2}: Codebook K=1024 (the prior predicts the student's codes)",
        lambda: composed("train_stage2").prior.n_codes,
    ),
    Row(
        "train_stage2: prior.n_codes -> logits",
        1024,
        f"{S3}: Actor output 1024-way categorical skill distribution",
        lambda: stage2_models()[1].head[-1].out_features,
    ),
    Row(
        "train_stage2: prior.history",
        5,
        f"{S2}: Prior-history input 5 proprioceptive frames",
        lambda: stage2_models()[1].frame_emb.shape[0],
    ),
    Row(
        "train_stage2: prior.p_mask",
        0.3,
        f"{S2}: Modality-masking probability 0.3",
        lambda: stage2_models()[1].cfg.p_mask,
    ),
    # Stage II: distillation
    Row(
        "train_stage2: distill -> Distillation.optimizer",
        "AdamW",
        f"{S2}: Optimizer AdamW",
        lambda: type(stage2_optimizer()).__name__,
    ),
    Row("train_stage2: distill.learning_rate", 2e-4, f"{S2}: Learning rate 2e-4", DIST("learning_rate")),
    Row(
        "train_stage2: distill.num_steps_per_env",
        32,
        f"{S2}: Teacher data-collection horizon 32",
        DIST("num_steps_per_env"),
    ),
    Row("train_stage2: distill.minibatch_size", 8192, f"{S2}: Minibatch size 8,192", DIST("minibatch_size")),
    Row("train_stage2: distill.num_learning_epochs", 3, f"{S2}: Mini-epochs 3", DIST("num_learning_epochs")),
    Row(
        "train_stage2: num_envs (auto, CUDA)",
        4096,
        f"{S2}: Teacher data-collection environments 4,096",
        lambda: auto_num_envs("train_stage2"),
    ),
    Row("train_stage2: distill.max_grad_norm", 1.0, f"{S2}: Gradient clipping 1.0", DIST("max_grad_norm")),
    Row(
        "eval_stage2: prior_temperature",
        0.05,
        "Sec. 4 Implementation: sampling temperature 0.05 during inference",
        lambda: composed("eval_stage2").prior_temperature,
    ),
    # Stage III: post-training (composed `train_stage3`)
    Row(
        "train_stage3: critic -> TaskCritic transformer",
        (2, 512, 4, 1024),
        f"{S3}: Critic backbone 2-layer Transformer; model dimension 512; 4 attention heads; FFN dimension 1024",
        lambda: (
            len(stage3_critic().transformer.layers),
            stage3_critic().transformer.layers[0].self_attn.embed_dim,
            stage3_critic().transformer.layers[0].self_attn.num_heads,
            stage3_critic().transformer.layers[0].linear1.out_features,
        ),
    ),
    Row(
        "train_stage3: critic.head -> TaskCritic head",
        [512, 256, 1],
        f"{S3}: Critic head MLP [512,256,1]",
        lambda: [m.out_features for m in stage3_critic().head if isinstance(m, nn.Linear)],
    ),
    Row(
        "train_stage3: env.observations (critic inputs)",
        {"privileged", "goal", "height"},
        f"{S3}: Critic inputs privileged state, target location, local heightmap",
        lambda: set(composed("train_stage3").env.observations) - {"proprio"},
    ),
    Row(
        "train_stage3: post_training -> PostTraining.optimizer",
        "AdamW",
        f"{S3}: Optimizer AdamW",
        lambda: type(stage3_optimizer()).__name__,
    ),
    Row("train_stage3: post_training.learning_rate", 5e-5, f"{S3}: Learning rate 5e-5", POST3("learning_rate")),
    Row(
        "train_stage3: post_training.weight_decay",
        1e-6,
        f"{S3}: Weight decay 1e-6",
        lambda: {g["weight_decay"] for g in stage3_optimizer().param_groups}.pop(),
    ),
    Row("train_stage3: post_training.gamma", 0.99, f"{S3}: Discount factor 0.99", POST3("gamma")),
    Row("train_stage3: post_training.lam", 0.95, f"{S3}: GAE coefficient 0.95", POST3("lam")),
    Row("train_stage3: post_training.clip_param", 0.2, f"{S3}: PPO clipping coefficient 0.2", POST3("clip_param")),
    Row("train_stage3: post_training.num_steps_per_env", 32, f"{S3}: Rollout horizon 32", POST3("num_steps_per_env")),
    Row("train_stage3: post_training.minibatch_size", 8192, f"{S3}: Minibatch size 8,192", POST3("minibatch_size")),
    Row("train_stage3: post_training.num_learning_epochs", 2, f"{S3}: Mini-epochs 2", POST3("num_learning_epochs")),
    Row(
        "train_stage3: num_envs (auto, CUDA)",
        4096,
        f"{S3}: Number of environments 4,096",
        lambda: auto_num_envs("train_stage3"),
    ),
    Row("train_stage3: post_training.max_grad_norm", 1.0, f"{S3}: Gradient clipping 1.0", POST3("max_grad_norm")),
    Row("train_stage3: post_training.kl_coef", 0.01, f"{S3}: KL coefficient lambda_KL 0.01", POST3("kl_coef")),
    Row(
        "train_stage3: post_training.guidance_weight",
        1.5,
        f"{S3}: CFG weight w_m 1.5 for all active modalities",
        POST3("guidance_weight"),
    ),
    Row(
        "train_stage3: post_training.prior_context",
        True,
        "Sec. 3.5: KL toward the CFG-guided (context) prior",
        POST3("prior_context"),
    ),
    Row(
        "eval_stage3: temperature",
        0.05,
        f"{S3}: Inference sampling temperature 0.05",
        lambda: composed("eval_stage3").temperature,
    ),
    Row(
        "SkillTokenPolicy(temperature=)",
        0.05,
        f"{S3}: Inference sampling temperature 0.05",
        lambda: default_arg(obj("chip.policies.skill_token", "SkillTokenPolicy"), "temperature"),
    ),
    Row(
        "eval_stage3: guidance_weight",
        0.0,
        "Sec. 4 Implementation: at control time a token is sampled from the task policy (CFG only in the KL prior)",
        lambda: composed("eval_stage3").guidance_weight,
    ),
    # downstream task rewards (env defaults + the task's, as train.py stage=3 task=… resolves them)
    *[
        Row(
            f"train_stage3 task={task}: rewards.{term}.weight",
            w,
            f"{TASKS}: {label}={w}",
            lambda task=task, term=term: task_reward(task, term),
        )
        for task, term, label, w in (
            ("navigation", "nav_pos", "w_pos", 4.0),
            ("navigation", "nav_improve", "w_improve", 2.0),
            ("navigation", "nav_collision", "w_collision", -10.0),
            ("navigation", "nav_root_velocity", "w_vel", -10.0),
            ("navigation", "nav_success", "w_success", 50.0),
            ("navigation", "nav_failure", "w_failure", -50.0),
            ("navigation", "nav_still", "w_still", 2.0),
            ("relocation", "reloc_target", "w_target", 4.0),
            ("relocation", "reloc_improve", "w_improve", 2.0),
            ("relocation", "reloc_success", "w_success", 20.0),
            ("relocation", "reloc_failure", "w_failure", -10.0),
            *[(t, "action_rate", "w_action_rate", -0.01) for t in ("navigation", "relocation")],
            *[(t, "energy", "w_energy", -0.0001) for t in ("navigation", "relocation")],
            *[(t, "joint_limit", "w_joint_limit", -0.1) for t in ("navigation", "relocation")],
            *[(t, "undesired_contacts", "w_contact", -0.1) for t in ("navigation", "relocation")],
        )
    ],
    Row(
        "train_stage3 task=compositional: rewards",
        "navigation + relocation terms",
        "Compositional Task: the observations and rewards are replaced by those of object relocation",
        lambda: (
            "navigation + relocation terms"
            if task_env("compositional").rewards == {**task_env("navigation").rewards, **task_env("relocation").rewards}
            else "other"
        ),
    ),
    Row(
        "rewards.nav_position(scale=)",
        0.5,
        "Scene Navigation: r_pos = exp(-max(d - d_th, 0) / 0.5)",
        lambda: default_arg(obj("chip.envs.tasks.rewards", "nav_position"), "scale"),
    ),
    Row(
        "rewards.object_target(scale=)",
        0.5,
        "Object Relocation: r_target = exp(-d / 0.5)",
        lambda: default_arg(obj("chip.envs.tasks.rewards", "object_target"), "scale"),
    ),
    Row(
        "train_stage3 task=relocation: task_cfg.hold_s",
        2.5,
        "Object Relocation: distance below 0.15 m for 2.5 s",
        lambda: task_cfg("relocation").hold_s,
    ),
    # observation / context sizes (the prior's schema and the functions that compute them)
    Row(
        "ContextSchema.height, SimulatorBase heightmap",
        ((16, 16), 16, 1.6),
        f"{TASKS}: local 16x16 heightmap covering 1.6 m x 1.6 m",
        lambda: (
            schema().height,
            default_arg(obj("chip.sim.base", "SimulatorBase.__init__"), "heightmap_size"),
            default_arg(obj("chip.sim.base", "SimulatorBase.__init__"), "heightmap_extent"),
        ),
    ),
    Row(
        "ContextSchema.bps, BPS(n_points=, cap=)",
        ((512,), 512, 10.0),
        "Object Relocation: 512 basis points, distances min(., 10)",
        lambda: (
            schema().bps,
            default_arg(obj("chip.context.bps", "BPS.__init__"), "n_points"),
            default_arg(obj("chip.context.bps", "BPS.__init__"), "cap"),
        ),
    ),
    Row(
        "ObjectShapes.from_assets(n_samples=)",
        256,
        "Object Relocation: 256 points on the object surface",
        lambda: default_arg(obj("chip.context.shapes", "ObjectShapes.from_assets"), "n_samples"),
    ),
    Row(
        "proximity(decay=)",
        5.0,
        "Object Relocation: I = d / (|d| + eps) exp(-5 |d|)",
        lambda: default_arg(obj("chip.context.proximity", "proximity"), "decay"),
    ),
    Row(
        "ContextSchema.prox",
        (32, 3),
        f"{TASKS}: 96-D body-object interaction geometry (32 robot bodies)",
        lambda: schema().prox,
    ),
    Row(
        "ContextSchema.human_goal, object_goal",
        ((10,), (10,)),
        "Downstream Tasks: a shared padded 10-D target tensor",
        lambda: (schema().human_goal, schema().object_goal),
    ),
    Row(
        "human_goal(max_dist=)",
        4.0,
        "Compositional Task: displacement clipped to a maximum norm of 4 m",
        lambda: default_arg(obj("chip.context.goal", "human_goal"), "max_dist"),
    ),
    Row("ContextSchema.text", (512,), f"{TASKS}: optional normalized 512-D CLIP text feature", lambda: schema().text),
    Row(
        "tasks.context.PROMPTS",
        4,
        "Object Relocation: one of four action prompts, sampled uniformly",
        lambda: len(obj("chip.envs.tasks.context", "PROMPTS")),
    ),
    # evaluation protocol
    Row(
        "train_stage3 task=navigation: task_cfg.nav_distance",
        [1.5, 3.0],
        "Sec. 4 Tasks: target 1.5-3.0 m away",
        lambda: list(task_cfg("navigation").nav_distance),
    ),
    Row(
        "train_stage3 task=relocation: task_cfg.reloc_distance",
        [1.0, 2.0],
        "Sec. 4 Tasks: target 1.0-2.0 m away",
        lambda: list(task_cfg("relocation").reloc_distance),
    ),
    Row(
        "train_stage3 task=compositional: task_cfg.reloc_distance",
        [1.0, 2.0],
        "Sec. 4 Tasks: the compositional task relocates the object as Object Relocation",
        lambda: list(task_cfg("compositional").reloc_distance),
    ),
    Row(
        "train_stage3: env.success_radius",
        0.15,
        "Sec. 4 Tasks: success within 0.15 m of the target (xy)",
        lambda: task_env("navigation").success_radius,
    ),
    Row(
        "train_stage3: env.fall_height",
        0.2,
        "Sec. 4 Metrics: falling = base height below 0.2 m",
        lambda: task_env("navigation").fall_height,
    ),
    Row(
        "TaskCommand.compute_metrics collision_frame",
        1.0,
        "Sec. 4 Metrics: a non-foot body contacts the scene with a force greater than 1.0 N",
        collision_threshold_n,
    ),
    Row(
        "eval_stage3: episodes per room (CUDA)",
        100,
        "Sec. 4 Evaluation Protocol: each scene-task pair 100 episodes",
        lambda: episodes_per_room("cuda"),
    ),
    Row(
        "eval_stage3: episodes per room (CPU)",
        100,
        "Sec. 4 Evaluation Protocol: each scene-task pair 100 episodes",
        lambda: episodes_per_room("cpu"),
    ),
    Row(
        "goals.SPLITS[heldout]",
        10,
        "Sec. 4 Evaluation Protocol: ten scenes excluded from all training stages",
        lambda: len(obj("chip.envs.tasks.goals", "SPLITS")["heldout"]),
    ),
]


class Deviation(NamedTuple):
    where: str  # a PAPER row
    paper: Any
    code: Any  # exactly the code's default
    doc: str  # file
    heading: str  # its "## " heading that explains the deviation


DEVIATIONS: list[Deviation] = [
    Deviation("ContextSchema.prox", (32, 3), (30, 3), DOC, "Proximity features: 30 bodies, not 32"),
    Deviation("ContextSchema.text", (512,), (384,), DOC, "Text feature: 384-D MiniLM, not 512-D CLIP"),
    Deviation("eval_stage3: episodes per room (CPU)", 100, 1, DOC, "Evaluation on the CPU: 1 episode per room"),
]
DEVIATION = {d.where: d for d in DEVIATIONS}


def same(a: Any, b: Any) -> bool:
    """Equal, numbers to 1e-9 relative (1e-3 written as 0.001), sequences elementwise (list == tuple), a bool
    only to a bool."""
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


@pytest.mark.parametrize("row", PAPER, ids=[r.where for r in PAPER])
def test_code_default_is_the_papers_or_the_documented_deviation(row: Row) -> None:
    dev = DEVIATION.get(row.where)
    expected = row.paper if dev is None else dev.code
    got = row.read()
    what = (
        "the paper's" if dev is None else f"the documented deviation ({dev.doc}: '{dev.heading}'; paper {dev.paper!r})"
    )
    assert same(got, expected), f"{row.where} = {got!r}; expected {what} {expected!r} [{row.source}]"


@pytest.mark.parametrize("dev", DEVIATIONS, ids=[d.where for d in DEVIATIONS])
def test_deviations_are_rows_that_differ_and_are_documented(dev: Deviation) -> None:
    rows = [r for r in PAPER if r.where == dev.where]
    assert len(rows) == 1 and same(rows[0].paper, dev.paper), f"{dev.where}: no PAPER row with paper {dev.paper!r}"
    assert not same(dev.paper, dev.code), f"{dev.where}: not a deviation (paper = code = {dev.code!r}); drop it"
    text = (REPO_ROOT / dev.doc).read_text()
    assert f"## {dev.heading}\n" in text, f"{dev.doc} has no heading '## {dev.heading}'"


def test_rows_are_unique() -> None:
    assert len({r.where for r in PAPER}) == len(PAPER)
