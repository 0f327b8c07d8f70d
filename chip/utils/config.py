"""Hydra structured configs of the CLIs (``scripts/train.py``, ``scripts/eval.py``), registered in a ConfigStore.

``stage`` is a plain int field (Hydra cannot use an int as a config-group choice), so ``stage=1`` works as
typed and ``chip.stages.run`` dispatches on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from chip.envs.tracking.config import TrackingEnvConfig


@dataclass
class PPOConfig:
    """Stage-I PPO settings (paper supplement table "Key hyperparameters for Stage I")."""

    hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])
    activation: str = "elu"
    # not in the paper: 0.25 at env.action_scale 1 is BeyondMimic's joint-space exploration noise (chip.envs.actions)
    init_noise_std: float = 0.25
    obs_normalization: bool = True  # rsl-rl empirical normalisation of actor and critic inputs
    learning_rate: float = 1.0e-3
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    weight_decay: float = 1.0e-6  # AdamW
    gamma: float = 0.99
    lam: float = 0.95
    clip_param: float = 0.2
    entropy_coef: float = 0.005
    value_loss_coef: float = 1.0
    num_steps_per_env: int = 24  # rollout horizon
    minibatch_size: int = 24576  # => num_mini_batches = max(1, num_envs * horizon // minibatch_size)
    num_learning_epochs: int = 5
    max_grad_norm: float = 1.0
    use_clipped_value_loss: bool = True
    check_for_nan: bool = False  # rsl-rl's per-step NaN check syncs the device; the sim handles bad worlds


@dataclass
class TrainConfig:
    """``python scripts/train.py stage=1 expert=NAME [num_envs=… max_iterations=… device=… seed=… resume=PATH
    corpus=PATH]``. ``max_iterations`` counts the iterations of this invocation (also after ``resume``)."""

    stage: int = 1
    expert: str = "trashcan"
    corpus: str = "data/corpus"
    num_envs: int = 4096
    max_iterations: int = 2000
    device: str = "auto"  # auto = cuda if available, else cpu
    seed: int = 0
    resume: str | None = None  # checkpoint path; continues its run (iteration, optimizer, normaliser)
    run_dir: str | None = None  # default runs/stage1/<expert>/<timestamp>
    save_interval: int = 50
    keep_checkpoints: int = 3  # newest model_*.pt written by this invocation kept (0 = all); others never deleted
    log_git_diff: bool = True  # rsl-rl writes <run_dir>/git/*.diff: commit, status and uncommitted diff of the repo
    env: TrackingEnvConfig = field(default_factory=TrackingEnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)


@dataclass
class EvalConfig:
    """``python scripts/eval.py stage=1 expert=NAME checkpoint=PATH [num_episodes=… video=true]``."""

    stage: int = 1
    expert: str = "trashcan"
    checkpoint: str | None = None
    corpus: str | None = None  # default: the corpus the checkpoint was trained on
    device: str = "auto"
    seed: int = 0
    num_envs: int = 256  # parallel evaluation worlds
    num_episodes: int = 0  # 0 = one episode per clip of the expert
    horizon_s: float = 20.0  # each episode runs from the clip start for min(clip length, horizon_s)
    output: str | None = None  # JSON path; default <checkpoint dir>/eval_<expert>.json
    video: bool = False  # render env 0 to MP4
    video_path: str | None = None  # default <checkpoint dir>/eval_<expert>.mp4
    video_width: int = 640
    video_height: int = 480


class ConfigError(ValueError):
    """A config value is out of range; the message names the field and what was expected."""


def _get(cfg, dotted: str):
    for key in dotted.split("."):
        cfg = cfg[key]
    return cfg


def _check(cfg, what: str, rules: dict[str, tuple[type, str, float]]) -> None:
    """Raise ``ConfigError`` for the first field not of ``type`` or not ``op`` (">=" or ">") its bound."""
    for name, (kind, op, bound) in rules.items():
        v = _get(cfg, name)
        typed = (isinstance(v, int) if kind is int else isinstance(v, (int, float)) and math.isfinite(v))
        if isinstance(v, bool) or not typed or not (v >= bound if op == ">=" else v > bound):
            num = "an integer" if kind is int else "a finite number"
            raise ConfigError(f"{what}: field '{name}': expected {num} {op} {bound}, got {v!r}")


TRAIN_RULES = {
    "max_iterations": (int, ">=", 1), "num_envs": (int, ">=", 1), "save_interval": (int, ">=", 1),
    "keep_checkpoints": (int, ">=", 0), "ppo.num_steps_per_env": (int, ">=", 1),
    "ppo.minibatch_size": (int, ">=", 1), "ppo.num_learning_epochs": (int, ">=", 1),
    "ppo.learning_rate": (float, ">", 0), "env.episode_length_s": (float, ">", 0),
}  # fmt: skip
EVAL_RULES = {"horizon_s": (float, ">", 0), "num_envs": (int, ">=", 1), "num_episodes": (int, ">=", 0)}


def validate_train_config(cfg) -> None:
    """Check a ``TrainConfig``-shaped config before any work (``ConfigError`` naming the field)."""
    _check(cfg, "train config", TRAIN_RULES)


def validate_eval_config(cfg) -> None:
    """Check an ``EvalConfig``-shaped config before any work (``ConfigError`` naming the field)."""
    _check(cfg, "eval config", EVAL_RULES)


def register_configs() -> None:
    """Register the schemas under the names used by ``configs/train.yaml`` and ``configs/eval.yaml``."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="eval_schema", node=EvalConfig)
