"""Hydra structured configs of the CLIs (``scripts/train.py``, ``scripts/eval.py``) for Stages I and II,
registered in a ConfigStore (Stage III: ``chip.stages.stage3_config``).

``stage`` is a plain int field (Hydra cannot use an int as a config-group choice), so ``stage=1`` works as
typed and ``chip.stages.run`` dispatches on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from chip.algorithms.distillation import DistillationConfig
from chip.algorithms.ppo import PPOConfig
from chip.envs.tracking.config import TrackingEnvConfig
from chip.models.prior import PriorConfig
from chip.models.student import StudentConfig
from chip.motion.split import LIBRARY_SPLITS
from chip.sim.backends import BACKENDS
from chip.utils.config import ConfigError, check_choice, check_fields

# below this an eval can report 100 % success for a policy that does nothing: on the synthetic walking clips the
# zero-action policy is first terminated after 0.78 s, a random one after 0.22-0.42 s (measured, docs/reliability.md)
MIN_EVAL_HORIZON_S = 1.0
ACTIVATIONS = (
    "elu",
    "selu",
    "relu",
    "crelu",
    "lrelu",
    "tanh",
    "sigmoid",
    "softplus",
    "gelu",
    "swish",
    "mish",
    "identity",
)  # rsl-rl's resolve_nn_activation (lower-case)


@dataclass
class TrainConfig:
    """``python scripts/train.py stage=1 expert=NAME [num_envs=… max_iterations=… device=… seed=… resume=PATH
    corpus=PATH]``. ``max_iterations`` counts the iterations of this invocation (also after ``resume``)."""

    stage: int = 1
    expert: str = "trashcan"
    corpus: str = "data/corpus"
    num_envs: int = 0  # 0 = auto: 4096 on CUDA, 64 on the CPU (per rank under torchrun); num_envs=N always wins
    max_iterations: int = 2000
    device: str = "auto"  # auto = cuda if available, else cpu
    seed: int = 0
    resume: str | None = None  # checkpoint path; continues its run (iteration, optimizer, normaliser)
    run_dir: str | None = None  # default runs/stage1/<expert>/<timestamp>
    save_interval: int = 50
    keep_checkpoints: int = 3  # newest model_*.pt written by this invocation kept (0 = all); others never deleted
    log_git_diff: bool = True  # rsl-rl writes <run_dir>/git/*.diff: commit, status and uncommitted diff of the repo
    split: str = "train"  # the only value training accepts: the reserved held-out real clips are for eval only
    env: TrackingEnvConfig = field(default_factory=TrackingEnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)


@dataclass
class EvalConfig:
    """``python scripts/eval.py stage=1 expert=NAME checkpoint=PATH [num_episodes=… video=true]``."""

    stage: int = 1
    expert: str = "trashcan"
    checkpoint: str | None = None
    corpus: str | None = None  # default: the corpus the checkpoint was trained on
    split: str = "train"  # train: the expert's training clips; real_heldout: only the reserved held-out real clips
    device: str = "auto"
    seed: int = 0
    num_envs: int = 256  # parallel evaluation worlds
    num_episodes: int = 0  # 0 = one episode per clip of the expert
    horizon_s: float = 20.0  # each episode runs from the clip start for min(clip length, horizon_s)
    output: str | None = None  # JSON path; default <checkpoint dir>/eval_<expert>.json (_real_heldout.json)
    video: bool = False  # render env 0 to MP4
    video_path: str | None = None  # default <checkpoint dir>/eval_<expert>.mp4
    video_width: int = 640
    video_height: int = 480


TRAIN_RULES = {
    "max_iterations": (int, ">=", 1),
    "num_envs": (int, ">=", 0),
    "save_interval": (int, ">=", 1),
    "keep_checkpoints": (int, ">=", 0),
    "ppo.num_steps_per_env": (int, ">=", 1),
    "ppo.minibatch_size": (int, ">=", 1),
    "ppo.num_learning_epochs": (int, ">=", 1),
    "ppo.learning_rate": (float, ">", 0),
    "env.episode_length_s": (float, ">", 0),
}
EVAL_RULES = {
    "horizon_s": (float, ">=", MIN_EVAL_HORIZON_S),
    "num_envs": (int, ">=", 1),
    "num_episodes": (int, ">=", 0),
}


def check_train_split(cfg, what: str) -> None:
    """Training sees only the 'train' side of the library: ``split=real_heldout`` is refused (one line)."""
    if cfg.get("split", "train") != "train":
        raise ConfigError(
            f"{what}: field 'split': training uses only split=train, got {cfg.split!r}; the "
            "reserved held-out real clips are for eval only (scripts/eval.py split=real_heldout)"
        )


def validate_train_config(cfg) -> None:
    """Check a ``TrainConfig``-shaped config before any work (``ConfigError`` naming the field)."""
    check_fields(cfg, "train config", TRAIN_RULES)
    check_train_split(cfg, "train config")
    check_choice(cfg, "train config", "env.sim_backend", BACKENDS)
    if str(cfg.ppo.activation).lower() not in ACTIVATIONS:
        raise ConfigError(
            f"train config: field 'ppo.activation': expected one of {list(ACTIVATIONS)}, got {cfg.ppo.activation!r}"
        )


def validate_eval_config(cfg) -> None:
    """Check an ``EvalConfig``-shaped config before any work (``ConfigError`` naming the field)."""
    check_fields(cfg, "eval config", EVAL_RULES)
    check_choice(cfg, "eval config", "split", LIBRARY_SPLITS)


# ------------------------------------------------------------------------------------------- Stage II
@dataclass
class Stage2Config:
    """``python scripts/train.py stage=2 experts=DIR [teachers=[locomotion,trashcan] num_envs=… max_iterations=…]``.

    ``experts``: a directory with ``<expert>/policy.pt`` (Stage I's layout, e.g. ``checkpoints``). ``teachers``:
    the experts to distil; null = every expert with a ``policy.pt`` in ``experts`` (at least one); a listed
    expert without its checkpoint is an error naming the file. ``allow_missing_experts``: distil even when the
    corpus holds categories whose expert is not in ``experts`` (default: refuse, naming them)."""

    stage: int = 2
    experts: str = "checkpoints"
    teachers: list[str] | None = None
    allow_missing_experts: bool = False
    corpus: str = "data/corpus"
    split: str = "train"  # the only value training accepts (the reserved held-out real clips are for eval only)
    num_envs: int = 0  # 0 = auto: 4096 on CUDA, 64 on the CPU (resolved before validation); num_envs=N wins
    max_iterations: int = 500
    device: str = "auto"
    seed: int = 0
    run_dir: str | None = None  # default runs/stage2/<timestamp>; with resume: the checkpoint's directory
    resume: str | None = None  # a stage-2 model_*.pt: continues its run (models, optimizer, iteration, β schedule)
    save_interval: int = 50
    env: TrackingEnvConfig = field(default_factory=TrackingEnvConfig)
    student: StudentConfig = field(default_factory=StudentConfig)  # the model's config; obs_dim/prop_dim: the data's
    prior: PriorConfig = field(default_factory=PriorConfig)  # the model's config; prop_dim, n_codes: the data's
    distill: DistillationConfig = field(default_factory=DistillationConfig)
    human_goal_horizon_s: float = 2.0  # human goal = the clip's root position this far ahead (clamped to its end)
    tf32: bool = True  # TF32 matmuls on CUDA (the prior's transformer dominates the update); no effect on CPU
    heldout_fraction: float = 0.1  # clips held out of distillation by name hash (chip.motion.split); eval scores
    # the prior's code accuracy on them


@dataclass
class Stage2EvalConfig:
    """``python scripts/eval.py stage=2 checkpoint=PATH [experts=DIR corpus=PATH num_episodes=… horizon_s=…]``."""

    stage: int = 2
    checkpoint: str | None = None
    experts: str | None = None  # default: the directory the checkpoint was distilled from
    corpus: str | None = None  # default: the checkpoint's corpus
    device: str = "auto"
    seed: int = 0
    num_envs: int = 256
    num_episodes: int = 0  # 0 = one episode per clip
    horizon_s: float = 20.0  # tracking episodes (student and teachers)
    accuracy_steps: int = 100  # student-driven steps whose states score the prior's top-k
    prior_horizon_s: float = 20.0  # the prior acting alone
    prior_temperature: float = 0.05
    fall_height_m: float = 0.4  # prior alone: fell = pelvis below this height
    output: str | None = None  # default <checkpoint dir>/eval_stage2.json


STAGE2_TRAIN_RULES = {
    "max_iterations": (int, ">=", 1),
    "num_envs": (int, ">=", 1),
    "save_interval": (int, ">=", 1),
    "distill.num_steps_per_env": (int, ">=", 1),
    "distill.minibatch_size": (int, ">=", 1),
    "distill.num_learning_epochs": (int, ">=", 1),
    "distill.learning_rate": (float, ">", 0),
    "student.n_codes": (int, ">=", 1),
    "prior.history": (int, ">=", 1),
    "human_goal_horizon_s": (float, ">=", 0),
    "env.episode_length_s": (float, ">", 0),
    "student.code_dim": (int, ">=", 1),
    "prior.d_model": (int, ">=", 1),
    "prior.n_layers": (int, ">=", 1),
    "prior.n_heads": (int, ">=", 1),
    "prior.d_ff": (int, ">=", 1),
    "prior.tokenizer_hidden": (int, ">=", 1),
    "heldout_fraction": (float, "in", (0, 1)),
}
# Stage II: the same bound as Stage I (a horizon shorter than the first fall reports 100 % success, or no falls)
STAGE2_EVAL_RULES = {
    "horizon_s": (float, ">=", MIN_EVAL_HORIZON_S),
    "num_envs": (int, ">=", 1),
    "num_episodes": (int, ">=", 0),
    "accuracy_steps": (int, ">=", 1),
    "prior_horizon_s": (float, ">=", MIN_EVAL_HORIZON_S),
    "prior_temperature": (float, ">", 0),
}


# the models' sizes that the data gives, filled at build time (``chip.stages.stage2.build_models``)
DATA_GIVEN = {
    "student.obs_dim": "the Stage-I actor observation width",
    "student.prop_dim": "the s^prop width",
    "prior.prop_dim": "the s^prop width",
}


def validate_stage2_config(cfg) -> None:
    """Check a resolved ``Stage2Config`` (``num_envs=0`` already replaced by ``announce_setup``)."""
    check_fields(cfg, "stage-2 train config", STAGE2_TRAIN_RULES)
    check_train_split(cfg, "stage-2 train config")
    check_choice(cfg, "stage-2 train config", "env.sim_backend", BACKENDS)
    d, h = cfg.prior.d_model, cfg.prior.n_heads
    if d % h:
        raise ConfigError(
            f"stage-2 train config: field 'prior.n_heads': {h} attention heads do not divide "
            f"prior.d_model={d}; expected a divisor of {d}"
        )
    for key, what in DATA_GIVEN.items():
        node, name = key.split(".")
        if cfg[node][name]:
            raise ConfigError(
                f"stage-2 train config: field '{key}' is given by the data ({what}), got "
                f"{cfg[node][name]}; leave it unset"
            )
    k, default = cfg.prior.n_codes, PriorConfig.n_codes
    if k not in (default, cfg.student.n_codes):
        raise ConfigError(
            f"stage-2 train config: field 'prior.n_codes': {k}, but the prior predicts the student's "
            f"codes (student.n_codes={cfg.student.n_codes}); set student.n_codes instead"
        )


def validate_stage2_eval_config(cfg) -> None:
    check_fields(cfg, "stage-2 eval config", STAGE2_EVAL_RULES)


def register_configs() -> None:
    """Register the schemas under the names used by ``configs/train.yaml`` and ``configs/eval.yaml``."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="eval_schema", node=EvalConfig)
    cs.store(name="train_stage2_schema", node=Stage2Config)
    cs.store(name="eval_stage2_schema", node=Stage2EvalConfig)
