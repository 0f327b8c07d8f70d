"""Typed Hydra config of ``python scripts/train.py stage=baseline method=tokenhsi|maskedmimic task=…``
(``configs/train_baseline.yaml``); saved beside every checkpoint as the run config. A baseline checkpoint is
evaluated by Stage III's command and evaluator (``python scripts/eval.py task=… checkpoint=PATH``:
``chip.stages.stage3_config.Stage3EvalConfig``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from chip.algorithms.post_training import PostTrainingConfig, TaskCriticConfig
from chip.baselines import METHODS
from chip.baselines.amp import AMPConfig
from chip.baselines.maskedmimic import MaskedMimicConfig
from chip.baselines.tokenhsi import TokenPolicyConfig
from chip.envs.tasks.config import TaskEnvConfig
from chip.envs.tracking.config import TrackingEnvConfig
from chip.utils.config import ConfigError, check_choice, check_fields


def token_ppo() -> PostTrainingConfig:
    """Stage III's PPO settings for a policy trained from scratch (choice): no KL (no prior), a larger learning
    rate and more epochs than fine-tuning, Stage I's entropy bonus."""
    return PostTrainingConfig(learning_rate=1.0e-4, num_learning_epochs=5, kl_coef=0.0, entropy_coef=0.005)


@dataclass
class TokenHSIConfig:
    policy: TokenPolicyConfig = field(default_factory=TokenPolicyConfig)
    ppo: PostTrainingConfig = field(default_factory=token_ppo)  # kl_coef, guidance_weight, prior_context: unused
    critic: TaskCriticConfig = field(default_factory=TaskCriticConfig)  # Stage III's critic
    amp: AMPConfig = field(default_factory=AMPConfig)


@dataclass
class BaselineConfig:
    """``python scripts/train.py stage=baseline method=tokenhsi task=navigation [num_envs=… max_iterations=…]``;
    ``method=maskedmimic`` distils the experts in ``experts`` on the clips of ``corpus`` and is task-agnostic
    (``task`` is recorded; the goal becomes a constraint at evaluation)."""

    stage: str = "baseline"
    method: str = "tokenhsi"  # one of chip.baselines.METHODS
    task: str = "navigation"  # tokenhsi: the task it is trained on (configs/task/)
    task_cfg: dict = field(default_factory=dict)
    corpus: str = "data/corpus"  # tokenhsi: the AMP style motions; maskedmimic: the clips it is distilled on
    experts: str = "checkpoints"  # maskedmimic: DIR/<expert>/policy.pt, as Stage II
    teachers: list[str] | None = None  # maskedmimic: the experts to distil (null = every one in experts)
    heldout_fraction: float = 0.1  # maskedmimic: clips held out by name hash, as Stage II
    num_envs: int = 0  # 0 = auto: 4096 on CUDA, 64 on the CPU
    max_iterations: int = 1000
    device: str = "auto"
    seed: int = 0
    run_dir: str | None = None  # default runs/baseline/<method>/<task>/<timestamp>
    save_interval: int = 50
    env: TaskEnvConfig = field(default_factory=TaskEnvConfig)  # tokenhsi: the task env (Stage III's env.*)
    tracking_env: TrackingEnvConfig = field(default_factory=TrackingEnvConfig)  # maskedmimic: Stage II's env
    human_goal_horizon_s: float = 2.0  # maskedmimic: the tracking env's human goal (Stage II's)
    tokenhsi: TokenHSIConfig = field(default_factory=TokenHSIConfig)
    maskedmimic: MaskedMimicConfig = field(default_factory=MaskedMimicConfig)


RULES = {
    "max_iterations": (int, ">=", 1),
    "num_envs": (int, ">=", 1),
    "save_interval": (int, ">=", 1),
    "tokenhsi.ppo.num_steps_per_env": (int, ">=", 1),
    "tokenhsi.ppo.minibatch_size": (int, ">=", 1),
    "tokenhsi.ppo.learning_rate": (float, ">", 0),
    "tokenhsi.amp.window": (int, ">=", 2),
    "tokenhsi.amp.updates": (int, ">=", 0),
    "tokenhsi.amp.batch_size": (int, ">=", 1),
    "tokenhsi.amp.style_weight": (float, ">=", 0),
    "tokenhsi.amp.task_weight": (float, ">=", 0),
    "maskedmimic.num_steps_per_env": (int, ">=", 1),
    "maskedmimic.minibatch_size": (int, ">=", 1),
    "maskedmimic.num_learning_epochs": (int, ">=", 1),
    "maskedmimic.learning_rate": (float, ">", 0),
    "maskedmimic.kl_weight": (float, ">=", 0),
    "maskedmimic.max_speed": (float, ">", 0),
}


def validate_baseline_config(cfg) -> None:
    """One ``ConfigError`` line for the first bad field (after ``num_envs=0`` is resolved)."""
    check_choice(cfg, "baseline train config", "method", METHODS)
    check_fields(cfg, "baseline train config", RULES)
    if cfg.tokenhsi.ppo.kl_coef != 0:
        raise ConfigError(
            "baseline train config: field 'tokenhsi.ppo.kl_coef': the TokenHSI-style policy has no "
            f"prior to regularise toward; expected 0, got {cfg.tokenhsi.ppo.kl_coef}"
        )
    future = list(cfg.maskedmimic.future_s)
    if not future or any(not t > 0 for t in future) or future != sorted(future):
        raise ConfigError(
            f"baseline train config: field 'maskedmimic.future_s': expected increasing times > 0 s, got {future}"
        )


def register_baseline_configs() -> None:
    """The schema, and the ``task_cfg/<task>`` nodes of the built-in tasks (stored as they register)."""
    from chip.envs.tasks.registry import task_names

    task_names()
    ConfigStore.instance().store(name="train_baseline_schema", node=BaselineConfig)
