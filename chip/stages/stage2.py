"""Stage II: distil the Stage-I experts into the VQ-VAE student and the interaction prior (paper Sec. 3.4).

Top to bottom: the teachers and the mixed env (its observation groups hold the student input o^E and, as
``proprio_history`` and ``context``, the prior's inputs: ``chip.envs.tracking.context``), one DAgger step, the
models, ``train`` (annealed teacher forcing, the loop of ``chip.algorithms.distillation``), the checkpoint, then
``evaluate`` (its loops: ``chip.eval.distillation``). Choices are listed in docs/stage2.md ("Stage-II wiring").

Per control step: the teacher (``ExpertMixture``, each env routed to the expert of its clip's category) labels
the state; the env executes ``Distillation.act`` (the teacher's action with probability β_k, else the student's).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from chip import repo_path
from chip.algorithms.distillation import (
    Distillation,
    DistillationBuffer,
    DistillationConfig,
    dagger_transition,
    teacher_forcing_probability,
)
from chip.context import BPS, ContextSchema
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.context import category_modalities, context_schema
from chip.envs.tracking.env import TrackingEnv
from chip.eval.distillation import per_category, prior_accuracy, prior_alone, student_vs_teacher, summarize
from chip.eval.tracking import evaluate_tracking, write_report
from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent
from chip.motion.categories import EXPERTS, expert_categories
from chip.policies import ExpertMixture
from chip.policies.skill import StudentPolicy, load_stage2_models, student_input, trained_record
from chip.policies.skill_token import SkillTokenPolicy
from chip.stages.config import Stage2Config, validate_stage2_config, validate_stage2_eval_config
from chip.stages.run_control import announce_setup, training_device
from chip.stages.run_loop import RunLoop, choose_run_dir
from chip.utils.checkpoint import (
    CheckpointError,
    check_optimizer_state,
    check_writable_dir,
    load_checkpoint,
    refuse_existing_run,
    refuse_to_replace,
    require_state_dicts,
    restore_rng_state,
    rng_state,
    save_checkpoint,
)
from chip.utils.config import ConfigError, typed_config
from chip.utils.kinds import STAGE2_EVAL_KIND, STAGE2_KIND

CHECKPOINT_KIND = STAGE2_KIND
EVAL_KIND = STAGE2_EVAL_KIND  # the ``kind`` field of eval reports (an output= may replace only one of these)
POLICY_FILE = "policy.pt"  # the teachers' file inside DIR/<expert>/


# ------------------------------------------------------------------------------------------- teachers + env
def find_teachers(experts_dir: str, teachers) -> tuple[str, ...]:
    """The experts to distil: ``teachers`` if given (each must exist), else every ``DIR/<expert>/policy.pt``."""
    root = repo_path(experts_dir)
    if teachers:
        unknown = [t for t in teachers if t not in EXPERTS]
        if unknown:
            raise ConfigError(f"teachers: unknown experts {unknown}; available experts: {sorted(EXPERTS)}")
        missing = [f"{root / t / POLICY_FILE}" for t in teachers if not (root / t / POLICY_FILE).is_file()]
        if missing:
            raise FileNotFoundError(
                f"expert checkpoint(s) not found: {missing} (train them with `python "
                "scripts/train.py stage=1 expert=NAME` and copy policy.pt there)"
            )
        return tuple(teachers)
    found = tuple(e for e in EXPERTS if (root / e / POLICY_FILE).is_file())
    if not found:
        raise FileNotFoundError(
            f"no expert checkpoints in {root}: expected {root}/<expert>/{POLICY_FILE} for some of {list(EXPERTS)}"
        )
    return found


def corpus_categories(corpus: str) -> set[str]:
    """The motion categories present in ``corpus`` (read from each clip file's ``category`` field only)."""
    from chip.motion.clip import peek_category
    from chip.motion.library import discover_sources

    path = repo_path(corpus)
    if not path.exists():
        raise FileNotFoundError(f"motion corpus {corpus!r} not found; build it with `python scripts/make_data.py`")
    return {c for s in discover_sources(path) for f in s.files if (c := peek_category(f))}


def check_expert_coverage(
    corpus: str, experts_dir: str, teachers: tuple[str, ...], listed: bool, allow_missing: bool
) -> None:
    """Refuse (``ConfigError``) when the corpus holds categories whose expert is not distilled, naming them,
    unless ``allow_missing`` or the teachers were listed explicitly (``teachers=``: a deliberate subset); the
    categories left out are printed either way."""
    from chip.motion.categories import get_category

    left = sorted(c for c in corpus_categories(corpus) if get_category(c).expert not in teachers)
    if not left:
        return
    need = sorted({get_category(c).expert for c in left})
    if not (allow_missing or listed):
        raise ConfigError(
            f"the corpus holds categories {left} whose experts {need} have no "
            f"{experts_root(experts_dir)}/<expert>/{POLICY_FILE}; add them, list the experts to "
            "distil with teachers=[...], or pass allow_missing_experts=true"
        )
    print(f"[stage2] not distilled (no teacher): categories {left} (experts {need})")


def untrained_without(teachers: tuple[str, ...]) -> tuple[list[str], list[str], list[str]]:
    """(experts not distilled, modalities and object categories that only their categories provide): what no
    Stage-II sample will carry (``chip.envs.tracking.context.category_modalities``; text comes from the corpus)."""
    from chip.motion.categories import CATEGORY_OBJECT

    missing = [e for e in EXPERTS if e not in teachers]
    taught = [c for t in teachers for c in expert_categories(t)]
    left = [c for e in missing for c in expert_categories(e)]
    have = {m for c in taught for m in category_modalities(c)}
    modalities = sorted({m for c in left for m in category_modalities(c)} - have)
    return missing, modalities, [c for c in left if c in CATEGORY_OBJECT]


def announce_untrained(teachers: tuple[str, ...]) -> None:
    """One line, before training, naming what stays untrained because experts are missing (nothing if none)."""
    missing, modalities, objects = untrained_without(teachers)
    if missing:
        print(
            f"[stage2] experts {missing} not distilled: modalities {modalities} and object categories {objects} "
            "get no Stage-II sample and stay untrained (Stage III masks them, or refuses a task that needs them)"
        )


def trained_counts(alg: Distillation, schema: ContextSchema) -> dict[str, dict[str, int]]:
    """The checkpoint's record of what the prior was fed: ``trained_modalities`` {modality: samples with δ = 1},
    ``trained_objects`` {object category: samples with its BPS/proximity available}."""
    from chip.motion.categories import CATEGORIES, CATEGORY_OBJECT

    per_cat = dict(zip(CATEGORIES, alg.trained_categories.tolist(), strict=True))
    return {
        "trained_modalities": dict(zip(schema.names, alg.trained_modalities.tolist(), strict=True)),
        "trained_objects": {c: per_cat[c] for c in CATEGORY_OBJECT},
    }


def restore_counts(alg: Distillation, ckpt: dict, schema: ContextSchema) -> None:
    """A resume continues the checkpoint's counts (``trained_record`` refused one without them at load)."""
    from chip.motion.categories import CATEGORIES

    modalities, objects = trained_record(ckpt)
    alg.trained_modalities = torch.tensor([int(modalities.get(m, 0)) for m in schema.names])
    alg.trained_categories = torch.tensor([int(objects.get(c, 0)) for c in CATEGORIES])


def experts_root(experts_dir: str) -> Path:
    return repo_path(experts_dir)


def load_mixed_library(
    corpus: str, teachers: tuple[str, ...], device: str, split: str = "all", heldout_fraction: float = 0.0
):
    """One motion library over every category of ``teachers`` (the corpus's source weights, as in Stage I);
    ``split`` 'train' / 'heldout' keeps the clips of that side of ``chip.motion.split`` at ``heldout_fraction``.
    The library is always the ``MotionLibrary(split="train")`` side: the reserved held-out real clips never
    reach distillation or its eval."""
    from chip.motion.library import EmptyCorpusError, MotionLibrary
    from chip.motion.split import split_filter

    path = repo_path(corpus)
    if not path.exists():
        raise FileNotFoundError(f"motion corpus {corpus!r} not found; build it with `python scripts/make_data.py`")
    categories = [c for t in teachers for c in expert_categories(t)]
    try:
        return MotionLibrary(
            path, device, categories=categories, clip_filter=split_filter(split, heldout_fraction), split="train"
        )
    except EmptyCorpusError as e:
        raise EmptyCorpusError(
            f"corpus {path} has no {'' if split == 'all' else split + ' '}clips for experts "
            f"{list(teachers)} ({categories}; held-out fraction {heldout_fraction})"
        ) from e


def check_teacher_layout(mixture: ExpertMixture, env: TrackingEnv) -> None:
    """Every teacher must read the env's observation groups at their sizes (same ``env.obs_objects``)."""
    sizes = {g: s["size"] for g, s in env.obs_schema.items()}
    for name, policy in zip(mixture.names, mixture.experts, strict=True):
        bad = {g: (n, sizes.get(g)) for g, n in policy.obs_sizes.items() if sizes.get(g) != n}
        if bad:
            raise CheckpointError(
                f"expert '{name}' was trained on other observation sizes than this env "
                f"(group: (checkpoint, env)) {bad}; use the env settings it was trained with"
            )


def check_obs_layout(saved: dict, current: dict, path, hint: str) -> None:
    """A checkpoint's observation groups (its ``obs_schema``) must be this env's, at the same sizes."""
    sizes = lambda schema: {g: v["size"] for g, v in schema.items()}  # noqa: E731
    was, now = sizes(saved), sizes(current)
    if was != now:
        raise CheckpointError(f"{path}: observation groups {was} do not match this env's {now}; {hint}")


# ------------------------------------------------------------------------------------------- per-step inputs
def teacher_index(mixture: ExpertMixture, env: TrackingEnv) -> torch.Tensor:
    """(N,) index into ``mixture.names`` of each env's expert (its clip's category)."""
    return mixture.expert_index(env.lib.clip_category[env.clip_ids])


def dagger_step(env, alg: Distillation, obs, iteration: int):
    """One DAgger step, as rsl-rl's runners step: ``alg.act`` (the teacher labels the state, the β-mixed action
    is returned), ``env.step``, ``alg.process_env_step`` (the labelled state into the storage); the next obs."""
    actions = alg.act(obs, iteration=iteration)
    obs = env.step(actions)[0]
    alg.process_env_step()
    return obs


def collect_step(env, mixture: ExpertMixture, alg: Distillation, buffer: DistillationBuffer, obs, iteration: int):
    """``dagger_step`` with an explicit ``buffer`` and ``mixture``'s experts as the teachers (the same
    ``dagger_transition`` and ``Distillation.act``); returns the next observations."""
    transition = dagger_transition(obs, alg.prior, *dagger_teacher(env, mixture)(obs))
    buffer.add(*transition)
    return env.step(alg.act(transition[0], obs["proprio"], transition[4], iteration))[0]


# ------------------------------------------------------------------------------------------- models
def build_models(cfg, obs_dim: int, prop_dim: int, schema: ContextSchema) -> tuple[VQStudent, InteractionPrior]:
    """Student and prior of the run config's model configs (``cfg.student``, ``cfg.prior``), the data-given sizes
    filled in: o^E and s^prop widths of the env, the prior's codes = the student's codebook."""
    student_cfg = StudentConfig.from_dict(OmegaConf.to_container(cfg.student)).with_dims(obs_dim, prop_dim)
    prior_cfg = PriorConfig(**OmegaConf.to_container(cfg.prior)).with_dims(prop_dim, student_cfg.n_codes)
    return VQStudent(student_cfg), InteractionPrior(prior_cfg, schema)


def save(
    path: Path,
    student,
    prior,
    bps,
    schema,
    obs_schema,
    teachers,
    run_config,
    iteration: int,
    optimizer: torch.optim.Optimizer | None = None,
    *,
    trained_modalities: dict[str, int],
    trained_objects: dict[str, int],
    rng: dict | None = None,
) -> Path:
    """The Stage-II checkpoint (weights-only loadable): student, prior, BPS points, context schema, configs, the
    optimizer state (for ``resume``) and what the prior trained on (``trained_counts``; ``text_trained`` is
    derived from it)."""
    state = {
        "student_state_dict": student.state_dict(),
        "prior_state_dict": prior.state_dict(),
        "bps_state_dict": bps.state_dict(),
        "context_schema": schema.to_dict(),
        "student_config": student.cfg.to_dict(),
        "prior_config": prior.cfg.to_dict(),
        "obs_schema": obs_schema,
        "teachers": list(teachers),
        "trained_modalities": {m: int(trained_modalities.get(m, 0)) for m in schema.names},
        "trained_objects": {c: int(v) for c, v in trained_objects.items()},
        "text_trained": int(trained_modalities.get("text", 0)) > 0,
    }
    if optimizer is not None:
        state["optimizer_state_dict"] = optimizer.state_dict()
    if rng is not None:  # the random streams, continued by a resume (``rng_state``)
        state["rng_state"] = rng
    state["student_config"]["encoder_hidden"] = list(state["student_config"]["encoder_hidden"])
    state["student_config"]["decoder_hidden"] = list(state["student_config"]["decoder_hidden"])
    return save_checkpoint(path, state, run_config, CHECKPOINT_KIND, iteration)


# ------------------------------------------------------------------------------------------- train
def env_config(node) -> TrackingEnvConfig:
    return typed_config(TrackingEnvConfig, node)


MODEL_GROUPS = ("student", "prior")  # config groups whose sizes a resume takes from the checkpoint


def check_resumed_model_sizes(cfg: DictConfig, saved: dict, path: str) -> None:
    """A resume continues the checkpoint's models: a ``student.*`` / ``prior.*`` value that is neither the
    checkpoint's nor the default (so set on purpose) is refused with one line, never silently ignored."""
    defaults = OmegaConf.to_container(OmegaConf.structured(Stage2Config))
    for group in MODEL_GROUPS:
        was, default = saved.get(group, {}), defaults[group]
        for key, value in OmegaConf.to_container(cfg[group], resolve=True).items():
            if key in was and value != was[key] and value != default.get(key):
                raise ConfigError(
                    f"{group}.{key}={value} but {path} was trained with {group}.{key}={was[key]}: a "
                    "resume continues the checkpoint's models; drop the override or start a new run"
                )


def resumed_checkpoint(cfg: DictConfig, device: str) -> dict | None:
    """The ``resume=`` checkpoint, refused with one line when it cannot continue (no optimizer state, no trained
    counts) before anything is built; None for a fresh run."""
    if not cfg.resume:
        return None
    ckpt = load_checkpoint(cfg.resume, CHECKPOINT_KIND, map_location=device)
    trained_record(ckpt, str(cfg.resume))  # refused before anything is built
    require_state_dicts(ckpt, cfg.resume, ("student_state_dict", "prior_state_dict", "optimizer_state_dict"))
    return ckpt


def choose_teachers(cfg: DictConfig, ckpt: dict | None) -> tuple[str, ...]:
    """The experts to distil (a resume: the checkpoint's), their coverage of the corpus checked and what stays
    untrained said; a resume's ``teachers=`` and model sizes must be the checkpoint's."""
    teachers = find_teachers(cfg.experts, cfg.teachers if ckpt is None else ckpt["teachers"])
    if ckpt is None:
        check_expert_coverage(cfg.corpus, cfg.experts, teachers, bool(cfg.teachers), bool(cfg.allow_missing_experts))
    announce_untrained(teachers)
    if ckpt is not None and cfg.teachers and list(cfg.teachers) != list(ckpt["teachers"]):
        raise ConfigError(f"teachers={list(cfg.teachers)} but {cfg.resume} distils {ckpt['teachers']}")
    if ckpt is not None:
        check_resumed_model_sizes(cfg, ckpt["config"], cfg.resume)
    return teachers


def run_config_of(cfg: DictConfig, teachers: tuple[str, ...], ckpt: dict | None) -> dict:
    """The resolved config recorded with the run; a resume records the checkpoint's model sizes (they run)."""
    run_config = OmegaConf.to_container(cfg, resolve=True)
    run_config["teachers"] = list(teachers)
    if ckpt is not None:  # the models that run are the checkpoint's: record their sizes, not the defaults
        for group in MODEL_GROUPS:
            run_config[group] = {**run_config[group], **ckpt["config"].get(group, {})}
    return run_config


def restore(alg: Distillation, ckpt: dict, cfg: DictConfig, env: TrackingEnv, loop: RunLoop) -> None:
    """A resume continues the checkpoint's counts, optimizer (at this run's lr) and random streams."""
    restore_counts(alg, ckpt, alg.prior.schema)
    alg.optimizer.load_state_dict(ckpt["optimizer_state_dict"])
    check_optimizer_state(alg.optimizer, cfg.resume)  # swapped Adam moments: one line, not a failed first step
    restore_rng_state(ckpt.get("rng_state"), cfg.seed, int(ckpt["iteration"]), env.generator)
    loop.resumed(alg.optimizer, cfg.distill.learning_rate)


def dagger_teacher(env: TrackingEnv, mixture: ExpertMixture):
    """``Distillation.init_storage``'s teacher: each env's expert's action and its clip's category."""
    return lambda obs: (mixture.act(obs, teacher_index(mixture, env)).clone(), env.lib.clip_category[env.clip_ids])


def env_and_models(cfg: DictConfig, ckpt: dict | None, lib, mixture: ExpertMixture, device: str):
    """The mixed env (its observation groups hold the prior's inputs: proprio_history, H s^prop frames, and
    context) and the models: fresh ones sized by the env, or a resume's (their context schema, BPS points and
    history length). Returns (env, student, prior, bps, schema)."""
    try:
        student, prior, bps, schema = (
            (None, None, BPS(seed=cfg.seed).to(device), context_schema(lib))
            if ckpt is None
            else load_stage2_models(ckpt, device)
        )
    except CheckpointError as e:  # a resume's models: name its file
        if ckpt is None:
            raise
        raise CheckpointError(f"checkpoint {cfg.resume}: {e}") from e
    hist_len = int(cfg.prior.history) if ckpt is None else prior.cfg.history
    env = TrackingEnv(
        env_config(cfg.env),
        lib,
        num_envs=cfg.num_envs,
        device=device,
        seed=cfg.seed,
        context=(schema, bps, cfg.human_goal_horizon_s),
        history=hist_len,
    )
    check_teacher_layout(mixture, env)
    obs = env.get_observations()
    if ckpt is None:
        sizes = student_input(obs).shape[-1], obs["proprio"].shape[-1]
        student, prior = (m.to(device) for m in build_models(cfg, *sizes, schema))
    else:
        check_obs_layout(ckpt["obs_schema"], env.obs_schema, cfg.resume, "resume with the env settings of that run")
    return env, student.train(), prior.train(), bps, schema


class DaggerRollout:
    """``collect``: ``horizon`` DAgger steps into ``alg.storage`` (``dagger_step``: teacher labels, β-mixed
    actions); ``update``: the algorithm's update on it."""

    def __init__(self, env: TrackingEnv, mixture: ExpertMixture, alg: Distillation, horizon: int) -> None:
        self.env, self.alg, self.horizon, self.obs = env, alg, horizon, env.get_observations()
        self.obs_dim, self.prop_dim = student_input(self.obs).shape[-1], self.obs["proprio"].shape[-1]
        schema = alg.prior.schema
        alg.init_storage(
            DistillationBuffer(
                horizon,
                env.num_envs,
                self.obs_dim,
                alg.prior.cfg.history,
                self.prop_dim,
                {m: schema.shape(m) for m in schema.names},
                len(schema.names),
                env.num_actions,
                env.device,
            ),
            dagger_teacher(env, mixture),
        )

    def collect(self, it: int) -> dict:
        for _ in range(self.horizon):
            self.obs = dagger_step(self.env, self.alg, self.obs, it)
        return {}

    def update(self, it: int) -> dict:
        return self.alg.update(self.alg.storage)


def checkpoint_writer(alg: Distillation, env: TrackingEnv, loop: RunLoop, bps, schema, teachers):
    """``save(path, it)`` for the run loop: the models, the optimizer, what the prior trained on, the random streams."""

    def write(path: Path, it: int) -> Path:
        models, counts = (alg.student, alg.prior, bps, schema), trained_counts(alg, schema)
        rng = rng_state(env.generator)
        return save(path, *models, env.obs_schema, teachers, loop.run_config, it, alg.optimizer, **counts, rng=rng)

    return write


def train(cfg: DictConfig) -> Path:
    """Distil the experts in ``cfg.experts`` into student + prior; returns the last checkpoint path."""
    device = training_device(cfg.device)
    horizon = cfg.distill.num_steps_per_env
    cfg.num_envs = announce_setup("stage2", cfg, device, num_steps_per_env=horizon)[0]  # num_envs=0 (auto) resolved
    validate_stage2_config(cfg)
    ckpt = resumed_checkpoint(cfg, device)
    teachers = choose_teachers(cfg, ckpt)
    torch.manual_seed(cfg.seed)
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = bool(cfg.tf32)
    run_dir = choose_run_dir(cfg.run_dir, cfg.resume, "stage2")
    loop = RunLoop("stage2", run_dir, run_config_of(cfg, teachers, ckpt), cfg.resume, ckpt, refuse_existing_run)
    mixture = ExpertMixture.from_dir(experts_root(cfg.experts), teachers, device)
    lib = load_mixed_library(cfg.corpus, teachers, device, "train", cfg.heldout_fraction)
    env, student, prior, bps, schema = env_and_models(cfg, ckpt, lib, mixture, device)
    alg = Distillation(student, prior, DistillationConfig(**OmegaConf.to_container(cfg.distill)))
    if ckpt is not None:
        restore(alg, ckpt, cfg, env, loop)
    rollout = DaggerRollout(env, mixture, alg, horizon)
    print(
        f"[stage2] teachers={list(teachers)} clips={lib.num_clips} envs={env.num_envs} device={device} "
        f"o^E={rollout.obs_dim} s^prop={rollout.prop_dim} run_dir={loop.run_dir}"
    )
    write = checkpoint_writer(alg, env, loop, bps, schema, teachers)
    steps, stats = horizon * env.num_envs, partial(iteration_stats, alg)
    path = loop.learn(
        cfg.max_iterations, cfg.save_interval, steps, rollout.collect, rollout.update, write, stats, REPORT_KEYS
    )
    counts = trained_counts(alg, schema)
    print(
        f"[stage2] done; checkpoint {path}; samples per modality {counts['trained_modalities']}, per object "
        f"category {counts['trained_objects']}"
    )
    return path


REPORT_KEYS = ("bc", "loss_prior", "prior_top1", "perplexity", "teacher_forcing_beta", "env_steps_per_s")


def iteration_stats(alg: Distillation, it: int, collect_s: float, update_s: float) -> dict[str, float]:
    """Stage II's statistics beside the update's: timings, β_k, codes restarted in the iteration's last VQ update."""
    return {
        "collect_s": collect_s,
        "update_s": update_s,
        "teacher_forcing_beta": teacher_forcing_probability(it, alg.cfg),
        "restarted_codes": float(alg.student.quantizer.last_restarts),
    }


# ------------------------------------------------------------------------------------------- evaluate
def eval_output(cfg: DictConfig) -> Path:
    """``output=`` or ``eval_stage2.json`` beside the checkpoint; refused before anything loads if it would
    replace a file that is not a Stage-II report or its directory is not writable."""
    if not cfg.checkpoint:
        raise ConfigError("eval stage=2 needs checkpoint=PATH (a model_*.pt written by train.py stage=2)")
    validate_stage2_eval_config(cfg)
    out = Path(cfg.output) if cfg.output else Path(cfg.checkpoint).resolve().parent / "eval_stage2.json"
    refuse_to_replace(out, EVAL_KIND, "eval output")
    check_writable_dir(out.parent, "eval output directory")
    return out


def eval_env(
    cfg: DictConfig, ckpt: dict, lib, models, episode_s: float, num_envs: int, device: str, free: bool = False
) -> TrackingEnv:
    """The checkpoint's env with the prior's groups, episodes of ``episode_s``; ``free``: no reference to
    deviate from, so only a failed (bad) world ends an episode (falls are measured by ``prior_alone``)."""
    _, prior, bps, schema = models
    env_cfg = env_config(ckpt["config"]["env"])
    env_cfg.episode_length_s = episode_s
    if free:
        env_cfg.terminations = {k: v for k, v in env_cfg.terminations.items() if k == "bad_world"}
    context = (schema, bps, ckpt["config"]["human_goal_horizon_s"])
    return TrackingEnv(
        env_cfg, lib, num_envs=num_envs, device=device, seed=cfg.seed, context=context, history=prior.cfg.history
    )


def tracking_tables(env: TrackingEnv, student, mixture: ExpertMixture, lib, cfg: DictConfig, num_episodes: int):
    """Student and teachers on the same clips (same seed): per-category tables, their comparison, the episodes."""
    teacher_fn = lambda obs: mixture.act(obs, teacher_index(mixture, env))  # noqa: E731
    reports = {}
    for name, act in (("student", StudentPolicy(student)), ("teacher", teacher_fn)):
        torch.manual_seed(cfg.seed)
        reports[name] = evaluate_tracking(env, act, num_episodes, cfg.horizon_s)
    tracking = {k: {"all": summarize(r["episodes"]), **per_category(r, lib)} for k, r in reports.items()}
    tracking["student_vs_teacher"] = student_vs_teacher(tracking)
    return tracking, reports


def heldout_accuracy(env: TrackingEnv, policy: SkillTokenPolicy, lib, fraction: float, steps: int):
    """The prior's code accuracy on clips distillation never saw (all clips if the split held none of these)."""
    from chip.motion.split import is_heldout

    held = [i for i, name in enumerate(lib.clip_names) if is_heldout(name, fraction)]
    accuracy = prior_accuracy(env, policy, steps, torch.tensor(held or list(range(lib.num_clips))))
    clips = {
        "split": "heldout" if held else "all (no held-out clips of these experts)",
        "heldout_fraction": fraction,
        "clips": [lib.clip_names[i] for i in held],
    }
    return accuracy, clips


def evaluate(cfg: DictConfig) -> dict:
    """Student vs teachers (per category, same clips), prior top-k per modality subset, prior acting alone."""
    out, device = eval_output(cfg), training_device(cfg.device)
    ckpt = load_checkpoint(cfg.checkpoint, CHECKPOINT_KIND, map_location=device)
    saved, models, teachers = ckpt["config"], load_stage2_models(ckpt, device), tuple(ckpt["teachers"])
    student, prior, bps, schema = models
    experts_dir = cfg.experts or saved["experts"]
    find_teachers(experts_dir, teachers)
    mixture = ExpertMixture.from_dir(experts_root(experts_dir), teachers, device)
    lib = load_mixed_library(cfg.corpus or saved["corpus"], teachers, device)
    num_episodes = cfg.num_episodes or lib.num_clips
    episode_s, num_envs = max(cfg.horizon_s, cfg.prior_horizon_s) + 1.0, min(cfg.num_envs, num_episodes)
    env = eval_env(cfg, ckpt, lib, models, episode_s, num_envs, device)
    check_obs_layout(ckpt["obs_schema"], env.obs_schema, cfg.checkpoint, "evaluate it with its own env settings")
    check_teacher_layout(mixture, env)
    tracking, reps = tracking_tables(env, student, mixture, lib, cfg, num_episodes)
    policy = SkillTokenPolicy(prior, student, schema, bps, temperature=cfg.prior_temperature)
    accuracy, accuracy_clips = heldout_accuracy(env, policy, lib, float(saved["heldout_fraction"]), cfg.accuracy_steps)
    free_env = eval_env(cfg, ckpt, lib, models, cfg.prior_horizon_s + 1.0, env.num_envs, device, free=True)
    free = prior_alone(free_env, policy, cfg.prior_horizon_s, cfg.fall_height_m, cfg.seed)
    report = {
        "kind": EVAL_KIND,
        "checkpoint": str(cfg.checkpoint),
        "iteration": ckpt["iteration"],
        "teachers": list(teachers),
        "device": device,
        "horizon_s": cfg.horizon_s,
        "tracking": tracking,
        "prior_accuracy": accuracy,
        "prior_accuracy_clips": accuracy_clips,
        "prior_alone": free,
        **{f"{who}_episodes": rep["episodes"] for who, rep in reps.items()},  # student_, teacher_episodes
    }
    write_report(out, report)
    print(
        f"[stage2] student success {tracking['student']['all']['success_rate']:.2f} vs teacher "
        f"{tracking['teacher']['all']['success_rate']:.2f}; prior top1 {accuracy.get('all/top1', float('nan')):.2f};"
        f" prior-alone fall rate {free['fall_rate']:.2f}; eval written to {out}"
    )
    return report


# the public functions (scripts use these, never the rest): the stage's commands, the teachers, the mixed
# library and env config, the checkpoint's observation-layout check
__all__ = [
    "CHECKPOINT_KIND",
    "check_obs_layout",
    "env_config",
    "evaluate",
    "find_teachers",
    "load_mixed_library",
    "train",
]
