"""Stage II: distil the Stage-I experts into the VQ-VAE student and the interaction prior (paper Sec. 3.4).

Top to bottom: the teachers and the mixed env, the per-step inputs (student input o^E, the s^prop history, the
context from the clip and the sim), the models, ``train`` (DAgger with annealed teacher forcing, the loop of
``chip.algorithms.distillation``), the checkpoint, then ``evaluate``. Choices are listed in docs/stage2.md
("Stage-II wiring").

Per control step: the teacher (``ExpertMixture``, each env routed to the expert of its clip's category) labels
the state; the env executes ``Distillation.act`` (the teacher's action with probability β_k, else the student's).
"""

from __future__ import annotations

import datetime
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from chip import REPO_ROOT
from chip.algorithms.distillation import (
    Distillation,
    DistillationBuffer,
    DistillationConfig,
    teacher_forcing_probability,
)
from chip.context import BPS, ContextSchema, ObjectShapes
from chip.context.observe import GOAL_HUMAN, GOAL_NONE, GOAL_OBJECT, ContextObserver
from chip.envs.tracking.config import TrackingEnvConfig, upgrade_env_config
from chip.envs.tracking.env import TrackingEnv
from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent
from chip.motion.categories import CATEGORY_TABLE, EXPERTS, expert_categories
from chip.policies import ExpertMixture
from chip.policies.skill import PriorPolicy, StudentPolicy, load_stage2_models, student_input
from chip.stages.config import Stage2Config, validate_stage2_config, validate_stage2_eval_config
from chip.stages.run_control import (
    GracefulInterrupt,
    IterationReport,
    announce_setup,
    check_finite,
    signal_number,
)
from chip.stages.stage1 import TrainingInterrupted, record_config, resolve_device
from chip.utils.checkpoint import (
    CheckpointError,
    RunDirLock,
    check_writable_dir,
    clean_stale_tmp,
    load_checkpoint,
    refuse_existing_run,
    refuse_to_replace,
    save_checkpoint,
)
from chip.utils.config import ConfigError

CHECKPOINT_KIND = "chip.stage2"
EVAL_KIND = "chip.eval.stage2"  # the ``kind`` field of eval reports (an output= may replace only one of these)
LEGACY_EVAL_KEYS = ("checkpoint", "teachers", "tracking", "prior_accuracy")  # reports from before the kind field
POLICY_FILE = "policy.pt"  # the teachers' file inside DIR/<expert>/


# ------------------------------------------------------------------------------------------- teachers + env
def find_teachers(experts_dir: str, teachers) -> tuple[str, ...]:
    """The experts to distil: ``teachers`` if given (each must exist), else every ``DIR/<expert>/policy.pt``."""
    root = Path(experts_dir)
    if not root.is_absolute() and not root.exists():
        root = REPO_ROOT / experts_dir
    if teachers:
        unknown = [t for t in teachers if t not in EXPERTS]
        if unknown:
            raise ConfigError(f"teachers: unknown experts {unknown}; available experts: {sorted(EXPERTS)}")
        missing = [f"{root / t / POLICY_FILE}" for t in teachers if not (root / t / POLICY_FILE).is_file()]
        if missing:
            raise FileNotFoundError(f"expert checkpoint(s) not found: {missing} (train them with `python "
                                    "scripts/train.py stage=1 expert=NAME` and copy policy.pt there)")  # fmt: skip
        return tuple(teachers)
    found = tuple(e for e in EXPERTS if (root / e / POLICY_FILE).is_file())
    if not found:
        raise FileNotFoundError(f"no expert checkpoints in {root}: expected {root}/<expert>/{POLICY_FILE} for some "
                                f"of {list(EXPERTS)}")  # fmt: skip
    return found


def corpus_categories(corpus: str) -> set[str]:
    """The motion categories present in ``corpus`` (read from each clip file's ``category`` field only)."""
    from chip.motion.clip import peek_category
    from chip.motion.library import discover_sources

    path = Path(corpus)
    if not path.is_absolute() and not path.exists():
        path = REPO_ROOT / corpus
    if not path.exists():
        raise FileNotFoundError(f"motion corpus {corpus!r} not found; build it with `python scripts/make_data.py`")
    return {c for s in discover_sources(path) for f in s.files if (c := peek_category(f))}


def check_expert_coverage(corpus: str, experts_dir: str, teachers: tuple[str, ...], listed: bool,
                          allow_missing: bool) -> None:  # fmt: skip
    """Refuse (``ConfigError``) when the corpus holds categories whose expert is not distilled, naming them,
    unless ``allow_missing`` or the teachers were listed explicitly (``teachers=``: a deliberate subset); the
    categories left out are printed either way."""
    from chip.motion.categories import get_category

    left = sorted(c for c in corpus_categories(corpus) if get_category(c).expert not in teachers)
    if not left:
        return
    need = sorted({get_category(c).expert for c in left})
    if not (allow_missing or listed):
        raise ConfigError(f"the corpus holds categories {left} whose experts {need} have no "
                          f"{experts_root(experts_dir)}/<expert>/{POLICY_FILE}; add them, list the experts to "
                          "distil with teachers=[...], or pass allow_missing_experts=true")  # fmt: skip
    print(f"[stage2] not distilled (no teacher): categories {left} (experts {need})")


def experts_root(experts_dir: str) -> Path:
    root = Path(experts_dir)
    return root if root.is_absolute() or root.exists() else REPO_ROOT / experts_dir


def load_mixed_library(corpus: str, teachers: tuple[str, ...], device: str, split: str = "all",
                       heldout_fraction: float = 0.0):  # fmt: skip
    """One motion library over every category of ``teachers`` (the corpus's source weights, as in Stage I);
    ``split`` 'train' / 'heldout' keeps the clips of that side of ``chip.motion.split`` at ``heldout_fraction``.
    The library is always the ``MotionLibrary(split="train")`` side: the reserved held-out real clips never
    reach distillation or its eval."""
    from chip.motion.library import EmptyCorpusError, MotionLibrary
    from chip.motion.split import split_filter

    path = Path(corpus)
    if not path.is_absolute() and not path.exists():
        path = REPO_ROOT / corpus
    if not path.exists():
        raise FileNotFoundError(f"motion corpus {corpus!r} not found; build it with `python scripts/make_data.py`")
    categories = [c for t in teachers for c in expert_categories(t)]
    try:
        return MotionLibrary(path, device, categories=categories, clip_filter=split_filter(split, heldout_fraction),
                             split="train")  # fmt: skip
    except EmptyCorpusError as e:
        raise EmptyCorpusError(f"corpus {path} has no {'' if split == 'all' else split + ' '}clips for experts "
                               f"{list(teachers)} ({categories}; held-out fraction {heldout_fraction})") from e


def check_teacher_layout(mixture: ExpertMixture, env: TrackingEnv) -> None:
    """Every teacher must read the env's observation groups at their sizes (same ``env.obs_objects``)."""
    sizes = {g: s["size"] for g, s in env.obs_schema.items()}
    for name, policy in zip(mixture.names, mixture.experts, strict=True):
        bad = {g: (n, sizes.get(g)) for g, n in policy.obs_sizes.items() if sizes.get(g) != n}
        if bad:
            raise CheckpointError(f"expert '{name}' was trained on other observation sizes than this env "
                                  f"(group: (checkpoint, env)) {bad}; use the env settings it was trained with")  # fmt: skip


# ------------------------------------------------------------------------------------------- per-step inputs
def push_history(hist: torch.Tensor, prop: torch.Tensor, reset: torch.Tensor | None = None) -> torch.Tensor:
    """s^prop history (N, H, P), oldest first: drop the oldest, append ``prop``; envs in ``reset`` restart
    with ``prop`` repeated H times (episode start)."""
    hist = torch.cat((hist[:, 1:], prop[:, None]), 1)
    if reset is not None:
        hist = torch.where(reset[:, None, None], prop[:, None].expand_as(hist), hist)
    return hist


class ClipContext:
    """The prior's context for each env from its clip and the sim (``ContextObserver`` does the features).

    height: ``sim.heightmap()`` (floor + furniture, in closed form: ``EnvConfig.heightmap_objects`` is False, the
    objects reach the prior through bps/prox), available only for clips of a scene category
    (``Category.scene``: the paper's availability mask; locomotion, box transport and the object clips have no
    scene); bps/prox: the clip's own object (observation slot 0) where the clip has one; object clips → the
    object goal (that object's position at the clip's last frame), other clips → the human goal (the clip's root
    position ``horizon_s`` ahead, clamped to the clip's end); text: the clip's stored embedding.
    """

    def __init__(self, env: TrackingEnv, schema: ContextSchema, bps: BPS, horizon_s: float) -> None:
        from chip.assets.objects import get_object

        shapes = ObjectShapes.from_assets([get_object(a) for a in env.object_assets]).to(env.device) \
            if env.num_objects else None  # fmt: skip
        self.env, self.horizon_s = env, horizon_s
        self.observer = ContextObserver(schema, bps, shapes)
        self.scene_category = torch.tensor([c.scene for c in CATEGORY_TABLE], device=env.device)  # (categories,)

    def goal(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Each env's goal kind (N,) long and world target (N, 3) (see the class docstring)."""
        env, cmd, lib = self.env, self.env.command, self.env.lib
        clips, n = env.clip_ids, env.num_envs
        ahead = lib.query(clips, torch.minimum(env.times + self.horizon_s, lib.clip_length_s[clips]))
        target, kind = ahead.root_pos, torch.full((n,), GOAL_HUMAN, dtype=torch.long, device=env.device)
        if env.num_objects:
            has = cmd.obs_present()[:, 0]  # (N,) the clip has an object in observation slot 0
            end_pos = cmd.objects_in_slots(lib.query(clips, lib.clip_length_s[clips]), clips)[0]  # (N, M, 3)
            target = torch.where(has[:, None], cmd.to_obs_slots(end_pos)[:, 0], target)
            kind = torch.where(has, GOAL_OBJECT, kind)
        return kind, target

    def __call__(self) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        env, cmd, sim, lib = self.env, self.env.command, self.env.sim, self.env.lib
        clips, n = env.clip_ids, env.num_envs
        body_pos = sim.body_pos_w  # (N, 30, 3)
        root_pos, root_quat = body_pos[:, 0], sim.body_quat_w[:, 0]
        kind, target = self.goal()
        obj = dict(object_index=None)
        if env.num_objects:
            has = cmd.obs_present()[:, 0]
            slots = torch.arange(env.num_objects, device=env.device).expand(n, -1)
            index = torch.where(has, cmd.to_obs_slots(slots)[:, 0], -1)
            obj = dict(object_index=index, object_pos=cmd.to_obs_slots(sim.object_pos_w)[:, 0],
                       object_quat=cmd.to_obs_slots(sim.object_quat_w)[:, 0])  # fmt: skip
        names = self.observer.schema.names
        kind = torch.where(((kind == GOAL_HUMAN) & ("human_goal" in names)) |
                           ((kind == GOAL_OBJECT) & ("object_goal" in names)), kind, GOAL_NONE)  # fmt: skip
        self.goal_kind, self.goal_target = kind, target  # (N,), (N, 3) world frame: read by the prior-alone eval
        return self.observer(root_pos, root_quat, body_pos, heightmap=sim.heightmap(),
                             height_valid=self.scene_category[lib.clip_category[clips]], goal_kind=kind,
                             goal_target=target, text=lib.clip_text_embedding[clips], **obj)  # fmt: skip


def context_schema(lib) -> ContextSchema:
    """The paper's modalities; text only when the distilled clips hold text embeddings (else no text token
    exists, so none can enter a Stage-III policy or CFG term untrained)."""
    schema = ContextSchema()
    has_text = bool((lib.clip_text_embedding.norm(dim=-1) > 0).any())
    return schema if has_text else schema.without("text")


def teacher_index(mixture: ExpertMixture, env: TrackingEnv) -> torch.Tensor:
    """(N,) index into ``mixture.names`` of each env's expert (its clip's category)."""
    return mixture.expert_index(env.lib.clip_category[env.clip_ids])


def collect_step(env, mixture: ExpertMixture, alg: Distillation, context, buffer: DistillationBuffer, obs, hist,
                 iteration: int):  # fmt: skip
    """One DAgger step: store (o^E, s^prop history, context, δ, the *teacher's* action) for the state the env is
    in, execute the β-mixed action (``Distillation.act``), advance the history; returns (obs, hist)."""
    o_e = student_input(obs)
    ctx, avail = context()
    teacher_action = mixture.act(obs, teacher_index(mixture, env)).clone()
    buffer.add(o_e, hist, ctx, avail, teacher_action)  # the label is the teacher's, whoever acts
    obs, _, dones, _ = env.step(alg.act(o_e, obs["proprio"], teacher_action, iteration))
    return obs, push_history(hist, obs["proprio"], dones)


# ------------------------------------------------------------------------------------------- models
def build_models(cfg, obs_dim: int, prop_dim: int, schema: ContextSchema) -> tuple[VQStudent, InteractionPrior]:
    """Student and prior of the run config's model configs (``cfg.student``, ``cfg.prior``), the data-given sizes
    filled in: o^E and s^prop widths of the env, the prior's codes = the student's codebook."""
    student_cfg = StudentConfig.from_dict(OmegaConf.to_container(cfg.student)).with_dims(obs_dim, prop_dim)
    prior_cfg = PriorConfig(**OmegaConf.to_container(cfg.prior)).with_dims(prop_dim, student_cfg.n_codes)
    return VQStudent(student_cfg), InteractionPrior(prior_cfg, schema)


def save(path: Path, student, prior, bps, schema, obs_schema, teachers, run_config, iteration: int,
         optimizer: torch.optim.Optimizer | None = None) -> Path:  # fmt: skip
    """The Stage-II checkpoint (weights-only loadable): student, prior, BPS points, context schema, configs, and
    the optimizer state (for ``resume``)."""
    state = {"student_state_dict": student.state_dict(), "prior_state_dict": prior.state_dict(),
             "bps_state_dict": bps.state_dict(), "context_schema": schema.to_dict(),
             "student_config": student.cfg.to_dict(), "prior_config": prior.cfg.to_dict(),
             "obs_schema": obs_schema, "teachers": list(teachers),
             "text_trained": "text" in schema.names}  # fmt: skip
    if optimizer is not None:
        state["optimizer_state_dict"] = optimizer.state_dict()
    state["student_config"]["encoder_hidden"] = list(state["student_config"]["encoder_hidden"])
    state["student_config"]["decoder_hidden"] = list(state["student_config"]["decoder_hidden"])
    return save_checkpoint(path, state, run_config, CHECKPOINT_KIND, iteration)


load_models = load_stage2_models  # (ckpt, device) -> student, prior, bps, schema; chip.policies.skill owns it


# ------------------------------------------------------------------------------------------- train
def env_config(node) -> TrackingEnvConfig:
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrackingEnvConfig), node))


MODEL_GROUPS = ("student", "prior")  # config groups whose sizes a resume takes from the checkpoint


def check_resumed_model_sizes(cfg: DictConfig, saved: dict, path: str) -> None:
    """A resume continues the checkpoint's models: a ``student.*`` / ``prior.*`` value that is neither the
    checkpoint's nor the default (so set on purpose) is refused with one line, never silently ignored."""
    defaults = OmegaConf.to_container(OmegaConf.structured(Stage2Config))
    for group in MODEL_GROUPS:
        was, default = saved.get(group, {}), defaults[group]
        for key, value in OmegaConf.to_container(cfg[group], resolve=True).items():
            if key in was and value != was[key] and value != default.get(key):
                raise ConfigError(f"{group}.{key}={value} but {path} was trained with {group}.{key}={was[key]}: a "
                                  "resume continues the checkpoint's models; drop the override or start a new run")


def train(cfg: DictConfig) -> Path:
    """Distil the experts in ``cfg.experts`` into student + prior; returns the last checkpoint path."""
    from torch.utils.tensorboard import SummaryWriter

    device = resolve_device(cfg.device)
    announce_setup("stage2", cfg, device, num_steps_per_env=cfg.distill.num_steps_per_env)  # num_envs=0 -> auto
    validate_stage2_config(cfg)
    ckpt = load_checkpoint(cfg.resume, CHECKPOINT_KIND, map_location=device) if cfg.resume else None
    if ckpt is not None and "optimizer_state_dict" not in ckpt:
        raise CheckpointError(f"{cfg.resume}: no optimizer state (written before stage-2 resume existed); "
                              "start a new run, or pass it to eval instead")  # fmt: skip
    teachers = find_teachers(cfg.experts, cfg.teachers if ckpt is None else ckpt["teachers"])
    if ckpt is None:
        check_expert_coverage(cfg.corpus, cfg.experts, teachers, bool(cfg.teachers),
                              bool(cfg.allow_missing_experts))  # fmt: skip
    if ckpt is not None and cfg.teachers and list(cfg.teachers) != list(ckpt["teachers"]):
        raise ConfigError(f"teachers={list(cfg.teachers)} but {cfg.resume} distils {ckpt['teachers']}")
    if ckpt is not None:
        check_resumed_model_sizes(cfg, ckpt["config"], cfg.resume)
    torch.manual_seed(cfg.seed)
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = bool(cfg.tf32)
    run_config = OmegaConf.to_container(cfg, resolve=True)
    run_config["teachers"] = list(teachers)
    if ckpt is not None:  # the models that run are the checkpoint's: record their sizes, not the defaults
        for group in MODEL_GROUPS:
            run_config[group] = {**run_config[group], **ckpt["config"].get(group, {})}
    if cfg.run_dir:
        run_dir = Path(cfg.run_dir)
    elif ckpt is not None:
        run_dir = Path(cfg.resume).resolve().parent
    else:
        run_dir = REPO_ROOT / "runs" / "stage2" / datetime.datetime.now().strftime("%Y%m%d_%H%M%S")
    check_writable_dir(run_dir, "run_dir")  # a file there, read-only: one line now, not at the first save
    if ckpt is None:
        refuse_existing_run(run_dir)  # a fresh run never mixes its files with another run's

    mixture = ExpertMixture.from_dir(experts_root(cfg.experts), teachers, device)
    lib = load_mixed_library(cfg.corpus, teachers, device, "train", cfg.heldout_fraction)
    env = TrackingEnv(env_config(cfg.env), lib, num_envs=cfg.num_envs, device=device, seed=cfg.seed)
    check_teacher_layout(mixture, env)
    schema, bps = context_schema(lib), BPS(seed=cfg.seed).to(device)
    context = ClipContext(env, schema, bps, cfg.human_goal_horizon_s)

    obs = env.get_observations()
    prop_dim, obs_dim = obs["proprio"].shape[-1], student_input(obs).shape[-1]
    if ckpt is None:
        student, prior = build_models(cfg, obs_dim, prop_dim, schema)
        student, prior = student.to(device), prior.to(device)
    else:
        if {g: v["size"] for g, v in ckpt["obs_schema"].items()} != {g: v["size"] for g, v in env.obs_schema.items()}:
            raise CheckpointError(f"{cfg.resume}: observation schema {ckpt['obs_schema']} does not match this env's "
                                  f"{env.obs_schema}; resume with the env settings of that run")  # fmt: skip
        student, prior, bps, schema = load_models(ckpt, device)
        student.train(), prior.train()
        context = ClipContext(env, schema, bps, cfg.human_goal_horizon_s)
    alg = Distillation(student, prior, DistillationConfig(**OmegaConf.to_container(cfg.distill)))
    start_it = 0
    if ckpt is not None:
        alg.optimizer.load_state_dict(ckpt["optimizer_state_dict"])
        start_it = int(ckpt["iteration"]) + 1
        print(f"[stage2] resumed {cfg.resume} at iteration {start_it}")
    horizon, hist_len = cfg.distill.num_steps_per_env, prior.cfg.history  # the checkpoint's on resume
    shapes = {m: schema.shape(m) for m in schema.names}
    buffer = DistillationBuffer(horizon, env.num_envs, obs_dim, hist_len, prop_dim, shapes, len(schema.names),
                                env.num_actions, device)  # fmt: skip
    hist = obs["proprio"][:, None].repeat(1, hist_len, 1)  # (N, H, P)
    print(f"[stage2] teachers={list(teachers)} clips={lib.num_clips} envs={env.num_envs} device={device} "
          f"o^E={obs_dim} s^prop={prop_dim} run_dir={run_dir}")  # fmt: skip

    rollout = {"obs": obs, "hist": hist}

    def collect(it: int) -> float:
        """Collect ``horizon`` steps (teacher labels, β-mixed actions); returns the seconds it took."""
        start, obs, hist = time.time(), rollout["obs"], rollout["hist"]
        for _ in range(horizon):
            obs, hist = collect_step(env, mixture, alg, context, buffer, obs, hist, it)
        rollout["obs"], rollout["hist"] = obs, hist
        return time.time() - start

    def log(it: int, stats: dict, collect_s: float, update_s: float) -> None:
        stats["collect_s"], stats["update_s"] = collect_s, update_s
        stats["teacher_forcing_beta"] = teacher_forcing_probability(it, alg.cfg)
        stats["restarted_codes"] = float(student.quantizer.last_restarts)  # in the iteration's last VQ update
        stats["env_steps_per_s"] = horizon * env.num_envs / max(collect_s, 1e-9)
        for k, v in stats.items():
            writer.add_scalar(f"Stage2/{k}", v, it)
        report.print(it, stats, ("bc", "loss_prior", "prior_top1", "perplexity", "teacher_forcing_beta",
                                 "env_steps_per_s"))  # fmt: skip

    def checkpoint(it: int) -> Path:
        return save(run_dir / f"model_{it}.pt", student, prior, bps, schema, env.obs_schema, teachers, run_config,
                    it, alg.optimizer)  # fmt: skip

    with RunDirLock(run_dir), GracefulInterrupt() as stop:
        clean_stale_tmp(run_dir)
        record_config(run_dir, run_config, start_it, str(cfg.resume) if cfg.resume else None)
        writer = SummaryWriter(str(run_dir))
        report = IterationReport("stage2", start_it, cfg.max_iterations)
        path, done, saved = None, start_it - 1, None  # done: the last iteration whose update completed
        print("[stage2] collecting the first rollout; then one line per iteration with its ETA", flush=True)
        try:
            for it in range(start_it, start_it + cfg.max_iterations):
                collect_s = collect(it)  # an interrupt here drops this partial rollout
                with stop.critical():  # the update and the counter advance together
                    t = time.time()
                    stats = alg.update(buffer)
                    check_finite(stats, it, "stage2", path)
                    done = it
                log(it, stats, collect_s, time.time() - t)
                if (it + 1) % cfg.save_interval == 0 or it + 1 == start_it + cfg.max_iterations:
                    with stop.critical():
                        path, saved = checkpoint(it), it
        except KeyboardInterrupt as e:  # Ctrl-C / SIGTERM: keep the last finished iteration
            stop.restore()  # a second signal during the save takes the previous behaviour; the write is atomic
            if done >= start_it and saved != done:
                path = checkpoint(done)
            writer.flush()
            print(f"[stage2] interrupted after iteration {done}; saved {path}")
            raise TrainingInterrupted(signal_number(e), path) from None
        finally:
            writer.close()
    print(f"[stage2] done; checkpoint {path}")
    return path


# ------------------------------------------------------------------------------------------- evaluate
def summarize(episodes: list[dict]) -> dict:
    """Success, fall rate, frame-weighted MPJPE and anchor error of ``episodes`` (``evaluate_tracking`` rows)."""
    n, steps = max(len(episodes), 1), max(sum(e["steps"] for e in episodes), 1)
    fw = lambda k: sum(e[k] * e["steps"] for e in episodes) / steps  # noqa: E731
    return {"num_episodes": len(episodes), "success_rate": sum(e["success"] for e in episodes) / n,
            "fall_rate": sum(e["fell"] for e in episodes) / n, "mpjpe_m": fw("mpjpe_m"),
            "anchor_error_m": fw("anchor_error_m")}  # fmt: skip


def student_vs_teacher(tracking: dict, min_success_ratio: float = 0.9, max_mpjpe_ratio: float = 1.2) -> dict:
    """Per category (and 'all'): the student's success as a fraction of the teacher's and its MPJPE as a multiple
    of the teacher's, with the issue's goal (≥ 0.9 and ≤ 1.2) checked; a teacher at 0 % success gives ratio None."""
    out = {}
    for cat, t in tracking["teacher"].items():
        s = tracking["student"][cat]
        success = s["success_rate"] / t["success_rate"] if t["success_rate"] > 0 else None
        mpjpe = s["mpjpe_m"] / t["mpjpe_m"] if t["mpjpe_m"] > 0 else None
        out[cat] = {"success_ratio": success, "mpjpe_ratio": mpjpe,
                    "meets_goal": success is not None and mpjpe is not None
                    and success >= min_success_ratio - 1e-9 and mpjpe <= max_mpjpe_ratio + 1e-9}  # fmt: skip
    return out


def per_category(report: dict, lib) -> dict[str, dict]:
    cat_of = {name: CATEGORY_TABLE[int(c)].name for name, c in zip(lib.clip_names, lib.clip_category.tolist())}
    groups: dict[str, list] = {}
    for e in report["episodes"]:
        groups.setdefault(cat_of[e["clip"]], []).append(e)
    return {c: summarize(eps) for c, eps in sorted(groups.items())}


@torch.inference_mode()
def prior_accuracy(env, student, prior, context, steps: int, hist_len: int,
                   clip_ids: torch.Tensor | None = None) -> dict[str, float]:  # fmt: skip
    """Top-1/top-5 of the prior against the student's tokens on states the student visits, from the starts of
    ``clip_ids`` (indices into ``env.lib``, cycled over the envs; default every clip)."""
    from chip.eval.prior import code_accuracy

    n, dev = env.num_envs, env.device
    clip_ids = torch.arange(env.lib.num_clips, device=dev) if clip_ids is None else clip_ids.to(dev)
    obs = env.reset_to(torch.arange(n, device=dev), clip_ids[torch.arange(n, device=dev) % clip_ids.numel()],
                       torch.zeros(n, device=dev))  # fmt: skip
    hist = obs["proprio"][:, None].repeat(1, hist_len, 1)
    rows = {"hist": [], "avail": [], "codes": [], "ctx": []}
    for _ in range(steps):
        o_e = student_input(obs)
        ctx, avail = context()
        rows["hist"].append(hist)
        rows["avail"].append(avail)
        rows["ctx"].append(ctx)
        rows["codes"].append(student.codes(o_e))
        obs, _, dones, _ = env.step(student(o_e, obs["proprio"])[0])
        hist = push_history(hist, obs["proprio"], dones)
    ctx = {k: torch.cat([c[k] for c in rows["ctx"]]) for k in rows["ctx"][0]}
    return code_accuracy(prior, torch.cat(rows["hist"]), ctx, torch.cat(rows["avail"]), torch.cat(rows["codes"]))


@torch.inference_mode()
def prior_alone(env, policy: PriorPolicy, context, horizon_s: float, temperature: float, fall_height: float,
                seed: int) -> dict:  # fmt: skip
    """The prior acting without a reference: tokens sampled from softmax(logits / T), decoded by D_ψ. The env
    keeps only the bad-world termination; an env's rollout ends at its first done (clip end) or the horizon;
    fell = pelvis below ``fall_height`` (or a failed world)."""
    n, dev = env.num_envs, env.device
    gen = torch.Generator(device=dev).manual_seed(seed)
    obs = env.reset_to(torch.arange(n, device=dev), torch.arange(n, device=dev) % env.lib.num_clips,
                       torch.zeros(n, device=dev))  # fmt: skip
    hist = obs["proprio"][:, None].repeat(1, policy.history, 1)
    alive = torch.ones(n, dtype=torch.bool, device=dev)
    fell, steps = torch.zeros_like(alive), torch.zeros(n, device=dev)
    goal_dist = torch.full((n,), float("nan"), device=dev)  # at each env's last alive step
    for _ in range(max(1, int(horizon_s / env.dt))):
        ctx, avail = context()
        goal_dist = torch.where(alive, goal_distance(env, context), goal_dist)
        _, action = policy.act(hist, ctx, avail, temperature, gen)
        obs, _, dones, _ = env.step(action)
        fell |= alive & ((env.sim.body_pos_w[:, 0, 2] < fall_height) | env.last_terminated)
        steps += alive.float()
        alive &= ~(dones | fell)
        hist = push_history(hist, obs["proprio"], dones)
        if not bool(alive.any()):
            break
    kind = context.goal_kind
    by_kind = {name: goal_dist[(kind == k) & ~fell] for name, k in (("human", GOAL_HUMAN), ("object", GOAL_OBJECT))}
    return {"num_envs": n, "horizon_s": horizon_s, "temperature": temperature, "fall_height_m": fall_height,
            "fall_rate": float(fell.float().mean()), "mean_steps": float(steps.mean()),
            # distance to the goal token's target where the rollout ended, envs that did not fall
            **{f"goal_distance_{k}_m": float(d.mean()) if d.numel() else None for k, d in by_kind.items()},
            **{f"goal_envs_{k}": int(d.numel()) for k, d in by_kind.items()}}  # fmt: skip


def goal_distance(env, context: ClipContext) -> torch.Tensor:
    """(N,) distance to the context's goal target: human goal = pelvis to target in the plane; object goal = the
    clip's object (observation slot 0) to its target in 3-D; NaN without a goal."""
    root = env.sim.body_pos_w[:, 0]
    dist = (root[:, :2] - context.goal_target[:, :2]).norm(dim=-1)
    if env.num_objects:
        obj = env.command.to_obs_slots(env.sim.object_pos_w)[:, 0]
        dist = torch.where(context.goal_kind == GOAL_OBJECT, (obj - context.goal_target).norm(dim=-1), dist)
    return torch.where(context.goal_kind == GOAL_NONE, torch.nan, dist)


def evaluate(cfg: DictConfig) -> dict:
    """Student vs teachers (per category, same clips), prior top-k per modality subset, prior acting alone."""
    from chip.eval.tracking import evaluate_tracking, write_report

    if not cfg.checkpoint:
        raise ConfigError("eval stage=2 needs checkpoint=PATH (a model_*.pt written by train.py stage=2)")
    validate_stage2_eval_config(cfg)
    out = Path(cfg.output) if cfg.output else Path(cfg.checkpoint).resolve().parent / "eval_stage2.json"
    # before the checkpoint loads and the rollout: a wrong output= is refused at once, never replaced
    refuse_to_replace(out, EVAL_KIND, "eval output", legacy_keys=LEGACY_EVAL_KEYS)
    check_writable_dir(out.parent, "eval output directory")
    device = resolve_device(cfg.device)
    ckpt = load_checkpoint(cfg.checkpoint, CHECKPOINT_KIND, map_location=device)
    saved = ckpt["config"]
    student, prior, bps, schema = load_models(ckpt, device)
    teachers = tuple(ckpt["teachers"])
    experts_dir = cfg.experts or saved["experts"]
    find_teachers(experts_dir, teachers)
    mixture = ExpertMixture.from_dir(experts_root(experts_dir), teachers, device)
    lib = load_mixed_library(cfg.corpus or saved["corpus"], teachers, device)
    env_cfg = env_config(upgrade_env_config(saved.get("env", {})))
    env_cfg.episode_length_s = max(cfg.horizon_s, cfg.prior_horizon_s) + 1.0
    num_episodes = cfg.num_episodes or lib.num_clips
    env = TrackingEnv(env_cfg, lib, num_envs=min(cfg.num_envs, num_episodes), device=device, seed=cfg.seed)
    if {g: s["size"] for g, s in env.obs_schema.items()} != {g: s["size"] for g, s in ckpt["obs_schema"].items()}:
        raise CheckpointError(f"checkpoint {cfg.checkpoint}: observation schema does not match this env")
    check_teacher_layout(mixture, env)
    context = ClipContext(env, schema, bps, saved.get("human_goal_horizon_s", 2.0))
    hist_len = prior.cfg.history

    student_fn = StudentPolicy(student)
    teacher_fn = lambda obs: mixture.act(obs, teacher_index(mixture, env))  # noqa: E731
    torch.manual_seed(cfg.seed)
    rep_s = evaluate_tracking(env, student_fn, num_episodes, cfg.horizon_s)
    torch.manual_seed(cfg.seed)
    rep_t = evaluate_tracking(env, teacher_fn, num_episodes, cfg.horizon_s)
    tracking = {"student": {"all": summarize(rep_s["episodes"]), **per_category(rep_s, lib)},
                "teacher": {"all": summarize(rep_t["episodes"]), **per_category(rep_t, lib)}}
    tracking["student_vs_teacher"] = student_vs_teacher(tracking)
    # the prior's code accuracy on clips distillation never saw (all clips if the split held none of these)
    from chip.motion.split import is_heldout

    fraction = float(saved.get("heldout_fraction", 0.0))
    held = [i for i, name in enumerate(lib.clip_names) if is_heldout(name, fraction)]
    accuracy = prior_accuracy(env, student, prior, context, cfg.accuracy_steps, hist_len,
                              torch.tensor(held or list(range(lib.num_clips))))  # fmt: skip
    accuracy_clips = {"split": "heldout" if held else "all (no held-out clips of these experts)",
                      "heldout_fraction": fraction, "clips": [lib.clip_names[i] for i in held]}  # fmt: skip

    free_cfg = env_config(upgrade_env_config(saved.get("env", {})))
    # no reference to deviate from: only a failed (bad) world ends an episode; falls are measured below
    free_cfg.terminations = {k: v for k, v in free_cfg.terminations.items() if k == "bad_world"}
    free_cfg.episode_length_s = cfg.prior_horizon_s + 1.0
    free_env = TrackingEnv(free_cfg, lib, num_envs=env.num_envs, device=device, seed=cfg.seed)
    free = prior_alone(free_env, PriorPolicy(student, prior, bps, schema),
                       ClipContext(free_env, schema, bps, context.horizon_s), cfg.prior_horizon_s,
                       cfg.prior_temperature, cfg.fall_height_m, cfg.seed)  # fmt: skip

    report = {"kind": EVAL_KIND, "checkpoint": str(cfg.checkpoint), "iteration": ckpt["iteration"],
              "teachers": list(teachers), "device": device, "horizon_s": cfg.horizon_s, "tracking": tracking, "prior_accuracy": accuracy,
              "prior_accuracy_clips": accuracy_clips,
              "prior_alone": free, "student_episodes": rep_s["episodes"], "teacher_episodes": rep_t["episodes"]}  # fmt: skip
    write_report(out, report)
    print(f"[stage2] student success {tracking['student']['all']['success_rate']:.2f} vs teacher "
          f"{tracking['teacher']['all']['success_rate']:.2f}; prior top1 {accuracy.get('all/top1', float('nan')):.2f};"
          f" prior-alone fall rate {free['fall_rate']:.2f}; eval written to {out}")  # fmt: skip
    return report


__all__ = ["CHECKPOINT_KIND", "ClipContext", "find_teachers", "push_history", "student_input", "train", "evaluate"]
