"""Typed Hydra configs of Stage III (``python scripts/train.py stage=3 …`` / ``scripts/eval.py stage=3 …``).

Ablations are overrides: ``post_training.kl_coef=0`` (w/o prior regularisation), ``post_training.prior_context=false``
(KL to the unconditional prior), ``eval.py stage=3 prior_checkpoint=STAGE2.pt`` without ``checkpoint`` (pretrained
prior only).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from chip.algorithms.post_training import PostTrainingConfig, TaskCriticConfig
from chip.envs.tasks.config import TaskEnvConfig
from chip.utils.config import ConfigError, check_choice, check_fields


@dataclass
class Stage3Config:
    """``python scripts/train.py stage=3 task=navigation|relocation|compositional prior_checkpoint=STAGE2.pt
    [num_envs=…]``."""

    stage: int = 3
    task: str = "navigation"  # a registered task (chip.envs.tasks.registry), chosen by the Hydra group configs/task/
    # overrides of the task's typed config (task_cfg.hold_s=2.0); its node (configs/task/<task>.yaml
    # selects it) has the config's fields, unset (???) = the dataclass defaults
    task_cfg: dict = field(default_factory=dict)
    prior_checkpoint: str | None = None  # the Stage-II model_*.pt (train.py stage=2): prior, decoder, codebook
    num_envs: int = 0  # 0 = auto: 4096 on CUDA, 64 on the CPU (as Stages I and II); num_envs=N always wins
    max_iterations: int = 1000  # iterations of this invocation (also after resume)
    device: str = "auto"
    seed: int = 0
    run_dir: str | None = None  # default runs/stage3/<task>/<timestamp>; with resume: the checkpoint's directory
    resume: str | None = None  # a stage-3 model_*.pt: continues its run (π_φ, critic, optimizer, iteration)
    save_interval: int = 50
    allow_unseen_objects: bool = False  # true: post-train on env.objects the prior never saw (warned, recorded)
    env: TaskEnvConfig = field(default_factory=TaskEnvConfig)
    # PPO with the KL to the CFG-guided prior (Sec. 3.5): kl_coef, guidance_weight, prior_context, PPO coefficients
    post_training: PostTrainingConfig = field(default_factory=PostTrainingConfig)
    critic: TaskCriticConfig = field(default_factory=TaskCriticConfig)


@dataclass
class Stage3EvalConfig:
    """``python scripts/eval.py stage=3 task=… checkpoint=STAGE3.pt [split=heldout num_episodes=…]``; with
    ``prior_checkpoint=STAGE2.pt`` and no checkpoint: the Stage-II prior acting without RL ("pretrained prior only")."""

    stage: int = 3
    task: str = "compositional"  # a registered task, chosen by the Hydra group configs/task/
    task_cfg: dict = field(default_factory=dict)  # defaults < the checkpoint's task_cfg < these overrides
    checkpoint: str | None = None
    prior_checkpoint: str | None = None  # a Stage-II model_*.pt (without checkpoint=)
    split: str = "train"  # train = in-distribution rooms, heldout = the 10 held-out rooms
    scenes: list[str] | None = None  # a subset of the split's rooms
    device: str = "auto"
    seed: int = 0
    num_envs: int = 256
    num_episodes: int = 0  # 0 = the protocol below; else this many, spread over the rooms
    full_protocol: bool = False  # num_episodes=0: 100 per room (the paper's) on CUDA always, on the CPU only with
    # this flag (the CPU default is 1 per room, minutes instead of hours); the report's "protocol" says which
    temperature: float = 0.05  # token sampling temperature (paper: 0.05); 0 = argmax
    guidance_weight: float = 0.0  # > 0: classifier-free guided token logits (w_m, every active modality)
    text: bool | None = None  # relocation-phase text prompts; null = as trained
    output: str | None = None  # JSON (x.md: the table, the JSON to x.json); default <checkpoint dir>/
    # eval_stage3_<task>_<split>.json (+ .md table); a file this command did not write is never replaced
    video: bool = False  # render the first rollout (world 0) with its goal markers (MUJOCO_GL=egl headless)
    video_path: str | None = None  # default: the JSON path with .mp4 (a GIF without ffmpeg)
    video_width: int = 640
    video_height: int = 480


STAGE3_TRAIN_RULES = {
    "max_iterations": (int, ">=", 1),
    "num_envs": (int, ">=", 1),
    "save_interval": (int, ">=", 1),
    "post_training.num_steps_per_env": (int, ">=", 1),
    "post_training.minibatch_size": (int, ">=", 1),
    "post_training.num_learning_epochs": (int, ">=", 1),
    "post_training.learning_rate": (float, ">", 0),
    "post_training.kl_coef": (float, ">=", 0),
    "post_training.guidance_weight": (float, ">=", 0),
    "env.success_radius": (float, ">", 0),
}
STAGE3_EVAL_RULES = {
    "num_envs": (int, ">=", 1),
    "num_episodes": (int, ">=", 0),
    "temperature": (float, ">=", 0),
    "guidance_weight": (float, ">=", 0),
}


def check_rooms(cfg, train: bool) -> None:
    """Room ``split`` / ``scenes`` (``env.`` ones in training): one ``ConfigError`` line, before anything loads."""
    from chip.envs.tasks.goals import SPLITS

    prefix, what, node = ("env.", "stage-3 train config", cfg.env) if train else ("", "stage-3 eval config", cfg)
    check_choice(cfg, what, f"{prefix}split", sorted(SPLITS))
    ids = SPLITS[node.split]
    bad = [s for s in node.scenes or () if s not in ids]
    if bad:
        raise ConfigError(
            f"{what}: field '{prefix}scenes': {bad} are not rooms of split {node.split!r}; expected "
            f"ids among {ids[0]}..{ids[-1]}"
        )


def validate_stage3_config(cfg) -> None:
    check_fields(cfg, "stage-3 train config", STAGE3_TRAIN_RULES)
    check_rooms(cfg, train=True)
    if not cfg.prior_checkpoint and not cfg.get("resume"):
        raise ConfigError(
            "train.py stage=3 needs prior_checkpoint=PATH (a Stage-II model_*.pt written by train.py stage=2)"
        )


COMMITTED_STAGE3 = "checkpoints/stage3/{task}/policy.pt"  # the committed Stage-III checkpoint of a task, if any


def validate_stage3_eval_config(cfg, repo_root=None) -> None:
    """Check the fields and rooms; without ``checkpoint=`` and ``prior_checkpoint=`` use the committed Stage-III
    checkpoint of the task (``COMMITTED_STAGE3``) when there is one, else one ``ConfigError`` line saying what to
    pass."""
    from pathlib import Path

    check_fields(cfg, "stage-3 eval config", STAGE3_EVAL_RULES)
    check_rooms(cfg, train=False)
    if not cfg.checkpoint and not cfg.prior_checkpoint:
        committed = Path(repo_root or Path(__file__).resolve().parents[2]) / COMMITTED_STAGE3.format(task=cfg.task)
        if committed.is_file():
            cfg.checkpoint = str(committed)
            print(f"[stage3] no checkpoint= given: evaluating the committed {committed}")
            return
        raise ConfigError(
            f"eval.py stage=3 task={cfg.task} needs checkpoint=PATH (a model_*.pt of train.py "
            f"stage=3; none is committed at {COMMITTED_STAGE3.format(task=cfg.task)}) or "
            "prior_checkpoint=PATH (a Stage-II model_*.pt: the pretrained-prior-only baseline)"
        )


def register_stage3_configs() -> None:
    """The schemas, and the ``task_cfg/<task>`` nodes of the built-in tasks (stored as they register)."""
    from chip.envs.tasks.registry import task_names

    task_names()
    cs = ConfigStore.instance()
    cs.store(name="train_stage3_schema", node=Stage3Config)
    cs.store(name="eval_stage3_schema", node=Stage3EvalConfig)
