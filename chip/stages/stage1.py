"""Stage I: physics-based motion-imitation experts trained with rsl-rl PPO (paper Sec. 3.3, supplement).

Top to bottom: the rsl-rl config built from ``PPOConfig`` (algorithm ``chip.algorithms.ChipPPO``: AdamW with
the paper's weight decay), the runner that writes CHIP checkpoints, then ``train`` and ``evaluate`` (the two CLI
entry points). Checkpoints carry the env's observation schema (``obs_schema``), checked on resume and eval.

rsl-rl 5.5.1 notes. PPO's "adaptive" schedule changes the lr from the measured KL (target ``desired_kl``).
The actor's tanh output comes from ``chip.models.actor_critic.TanhMLPModel``; observations are normalised by
rsl-rl's ``EmpiricalNormalization`` (its statistics live in the actor/critic state dicts, so checkpoints and
``resume`` carry them).

Multi-process (``torchrun --nproc_per_node=N scripts/train.py stage=1 ...``, docs/multigpu.md): ``num_envs``
envs per rank on ``cuda:LOCAL_RANK`` (gloo on CPU), seeds ``seed + rank``, mini-batches sized for all N·num_envs
envs; rsl-rl's mechanism syncs weights, gradients, normalisers and lr (``ChipRunner._configure_multi_gpu``
only swaps its NCCL-only init for ``chip.utils.distributed``); rank 0 alone writes the run dir.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from rsl_rl.models import MLPModel
from rsl_rl.runners import OnPolicyRunner

from chip import REPO_ROOT, repo_path
from chip.algorithms.ppo import ChipPPO
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import TrackingEnv
from chip.envs.vecenv import RslRlVecEnv
from chip.models.actor_critic import ACTOR_GROUPS, CRITIC_GROUPS, TanhMLPModel, gaussian_distribution
from chip.motion.categories import expert_categories
from chip.stages.config import validate_eval_config, validate_train_config
from chip.stages.run_control import (
    GracefulInterrupt,
    TrainingInterrupted,
    announce_setup,
    record_config,
    signal_number,
    training_device,
)
from chip.stages.run_loop import choose_run_dir
from chip.utils import distributed
from chip.utils.checkpoint import (
    VIDEO_KIND,
    CheckpointError,
    IterationSnapshot,
    RunDirLock,
    check_optimizer_state,
    check_writable_dir,
    clean_stale_tmp,
    load_checkpoint,
    prune_checkpoints,
    refuse_existing_run,
    refuse_resume_overwrite,
    refuse_to_replace,
    require_state_dicts,
    restore_rng_state,
    rng_state,
    save_checkpoint,
    weights_mismatch,
)
from chip.utils.config import ConfigError, typed_config
from chip.utils.kinds import STAGE1_EVAL_KIND, STAGE1_KIND

CHECKPOINT_KIND = STAGE1_KIND
EVAL_KIND = STAGE1_EVAL_KIND  # the ``kind`` field of eval reports (an output= may replace only one of these)
POLICY_FILE = "policy.pt"  # actor + normaliser + config only (small; for later stages and for committing)
# config fields that must match between a checkpoint and the run that resumes it (besides the obs schema)
NETWORK_FIELDS = ("expert", "ppo.hidden_dims", "ppo.activation", "ppo.obs_normalization")


# errors caused by what the user passed; the CLIs print them as one line (scripts/train.py, scripts/eval.py)
def rsl_rl_config(ppo, num_envs: int, save_interval: int) -> dict:
    """The rsl-rl runner dict for ``ppo`` (a ``PPOConfig``); mini-batches = num_envs·horizon / minibatch size."""
    num_mini_batches = max(1, (num_envs * ppo.num_steps_per_env) // ppo.minibatch_size)
    dist = gaussian_distribution(ppo.init_noise_std)
    net = {
        "hidden_dims": list(ppo.hidden_dims),
        "activation": ppo.activation,
        "obs_normalization": ppo.obs_normalization,
    }
    return {
        "num_steps_per_env": ppo.num_steps_per_env,
        "save_interval": save_interval,
        "check_for_nan": ppo.check_for_nan,
        "obs_groups": {"actor": list(ACTOR_GROUPS), "critic": list(CRITIC_GROUPS)},
        "logger": "tensorboard",
        "actor": {"class_name": TanhMLPModel, **net, "distribution_cfg": dist},
        "critic": {"class_name": MLPModel, **net},
        "algorithm": {
            "class_name": ChipPPO,
            "num_learning_epochs": ppo.num_learning_epochs,
            "num_mini_batches": num_mini_batches,
            "clip_param": ppo.clip_param,
            "gamma": ppo.gamma,
            "lam": ppo.lam,
            "value_loss_coef": ppo.value_loss_coef,
            "entropy_coef": ppo.entropy_coef,
            "learning_rate": ppo.learning_rate,
            "max_grad_norm": ppo.max_grad_norm,
            "use_clipped_value_loss": ppo.use_clipped_value_loss,
            "schedule": ppo.schedule,
            "desired_kl": ppo.desired_kl,
            "weight_decay": ppo.weight_decay,
        },
    }


def schema_mismatch(saved: dict | None, schema: dict) -> str | None:
    """Why a checkpoint's ``obs_schema`` (None: it has none) does not fit ``schema``, or None."""
    if saved is None:
        return "checkpoint has no observation schema"
    return None if saved == schema else f"checkpoint {saved} vs this run {schema}"


class ChipRunner(OnPolicyRunner):
    """``OnPolicyRunner`` writing CHIP checkpoints (atomic, schema-versioned, with the resolved config).

    Pruning keeps the ``keep_checkpoints`` newest ``model_*.pt`` that this runner wrote (``self.written``).
    After each PPO update the finished iteration's state is cloned into ``self.snapshot``
    (``chip.utils.checkpoint.IterationSnapshot``): an interrupt saves that, never the live state.
    ``log_git_diff=False`` stops rsl-rl writing ``<log_dir>/git/*.diff`` (commit, status, uncommitted diff).
    """

    def __init__(
        self,
        env: TrackingEnv,
        train_cfg: dict,
        log_dir: str | None,
        device: str,
        run_config: dict,
        keep_checkpoints: int = 3,
        log_git_diff: bool = True,
    ) -> None:
        super().__init__(
            env if isinstance(env, RslRlVecEnv) else RslRlVecEnv(env), train_cfg, log_dir=log_dir, device=device
        )
        self.run_config = run_config
        self.keep_checkpoints = keep_checkpoints
        self.last_checkpoint: Path | None = None
        self.written: list[Path] = []  # model_*.pt written by this runner, oldest first
        self.writes_checkpoints = log_dir is not None
        self.snapshot = IterationSnapshot()  # the last finished iteration: what an interrupt saves
        self._next_iteration = self.current_learning_iteration
        self._ppo_update = self.alg.update
        self.alg.update = self._update_and_snapshot  # rsl-rl's learn() calls alg.update() once per iteration
        if log_git_diff:
            self.add_git_repo_to_log(str(REPO_ROOT / "chip"))
        else:
            self.logger.git_status_repos.clear()  # rsl-rl lists its own package (inside this repo's .venv) too

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's multi-GPU setup (same attributes and ``cfg["multi_gpu"]``), minus its NCCL-only assumption.

        rsl-rl 5.5.1 requires ``device == cuda:LOCAL_RANK`` and always calls ``init_process_group("nccl")``;
        this override validates the device with ``chip.utils.distributed`` (cpu is allowed) and joins the group
        with nccl on cuda / gloo on cpu, reusing a group that already exists (``train`` creates it).
        """
        info = distributed.dist_info()
        self.gpu_world_size, self.gpu_global_rank, self.gpu_local_rank = info.world_size, info.rank, info.local_rank
        self.is_distributed = info.is_distributed
        if not info.is_distributed:
            self.cfg["multi_gpu"] = None
            return
        self.cfg["multi_gpu"] = {"global_rank": info.rank, "local_rank": info.local_rank, "world_size": info.world_size}
        expected = distributed.device_for_rank(str(self.device), info)
        if str(self.device) != expected:
            raise distributed.DistributedError(
                f"runner device {self.device!r} on LOCAL_RANK={info.local_rank}: expected {expected!r}"
            )
        distributed.init_process_group(expected, info)

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        self._next_iteration = self.current_learning_iteration  # the iteration the next update finishes
        super().learn(num_learning_iterations, init_at_random_ep_len)

    def _update_and_snapshot(self) -> dict:
        """PPO's update, then (run-dir writer only) a snapshot of the now finished iteration (``self.snapshot``).

        rsl-rl sets ``current_learning_iteration`` only after the update, so until then an interrupt would see
        the previous iteration's number with half-updated weights; the snapshot is what an interrupt saves.
        """
        losses = self._ppo_update()
        if self.writes_checkpoints:
            steps = self.cfg["num_steps_per_env"] * self.env.num_envs * self.gpu_world_size  # logged after this
            self.snapshot.record(self._next_iteration, self.checkpoint_state(int(self.logger.tot_timesteps) + steps))
        self._next_iteration += 1
        return losses

    def checkpoint_state(self, elapsed_steps: int | None = None, infos: dict | None = None) -> dict:
        """The live training state as saved in ``model_*.pt`` (references the live tensors: clone to keep)."""
        state = self.alg.save()
        state["infos"] = infos
        state["obs_schema"] = self.env.unwrapped.obs_schema
        state["learning_rate"] = self.alg.learning_rate
        state["elapsed_steps"] = int(self.logger.tot_timesteps if elapsed_steps is None else elapsed_steps)
        state["world_size"] = int(self.gpu_world_size)  # informational: resume works with any number of ranks
        state["rng_state"] = rng_state(self.env.unwrapped.generator)  # a resume continues these streams
        return state

    def save(self, path: str, infos: dict | None = None) -> None:
        """rsl-rl's periodic / final save: the live state, which at those points is a finished iteration."""
        it = self.current_learning_iteration
        self.write_checkpoint(path, it, self.checkpoint_state(infos=infos))

    def write_checkpoint(self, path: str | Path, iteration: int, state: dict) -> Path:
        """Write ``model_<it>.pt`` and ``policy.pt`` of ``state`` (after ``iteration``), prune, mark it saved."""
        self.last_checkpoint = save_checkpoint(path, state, self.run_config, CHECKPOINT_KIND, iteration)
        policy = {k: state[k] for k in ("actor_state_dict", "obs_schema", "elapsed_steps")}
        policy["actor_state_dict"] = {k: v.cpu() for k, v in policy["actor_state_dict"].items()}  # loads anywhere
        save_checkpoint(
            Path(path).parent / POLICY_FILE,
            {**policy, "policy_only": True},
            self.run_config,
            CHECKPOINT_KIND,
            iteration,
        )
        self.written = [p for p in self.written if p != self.last_checkpoint] + [self.last_checkpoint]
        self.written = prune_checkpoints(self.written, self.keep_checkpoints)
        self.snapshot.mark_saved(iteration, self.last_checkpoint)
        return self.last_checkpoint

    def load_checkpoint(self, ckpt: dict, learning_rate: float | None = None) -> None:
        """Restore actor, critic (incl. normalisers), optimizer, lr and the step counter; continue after its
        iteration. ``learning_rate``: this run's ``ppo.learning_rate``; when it differs from the one the
        checkpoint's run was started with, it replaces the checkpoint's (possibly adapted) lr, else that lr
        continues."""
        self.alg.load(ckpt, load_cfg=None, strict=True)
        self.alg.learning_rate = float(ckpt.get("learning_rate", self.alg.learning_rate))
        was = _get(ckpt.get("config", {}), "ppo.learning_rate")
        if learning_rate is not None and was is not None and float(learning_rate) != float(was):
            print(
                f"[stage1] ppo.learning_rate={learning_rate} (the checkpoint's run: {was}, its lr now "
                f"{self.alg.learning_rate:.3g}): continuing with {learning_rate}"
            )
            self.alg.learning_rate = float(learning_rate)
        for group in self.alg.optimizer.param_groups:
            group["lr"] = self.alg.learning_rate
        self.logger.tot_timesteps = int(ckpt.get("elapsed_steps", 0))  # env steps so far continue, not restart
        self.current_learning_iteration = int(ckpt["iteration"]) + 1


# ------------------------------------------------------------------------------------------- shared setup
def load_library(corpus: str, expert: str, device: str, split: str = "train"):
    """The motion library of ``expert``'s categories from ``corpus``, with clear errors. ``split``: 'train'
    (training; leaves out the reserved held-out real clips) or 'real_heldout' (exactly those, for eval)."""
    from chip.motion.clip import peek_category
    from chip.motion.library import EmptyCorpusError, MotionLibrary, discover_sources

    categories = expert_categories(expert)
    path = repo_path(corpus)
    if not path.exists():
        raise FileNotFoundError(
            f"motion corpus {corpus!r} not found (also looked in {REPO_ROOT}); build it with "
            "`python scripts/make_data.py` or pass corpus=PATH (a clip directory or a corpus .yaml)"
        )
    try:
        return MotionLibrary(path, device, categories=list(categories), split=split)
    except EmptyCorpusError as e:
        if split != "train":
            raise EmptyCorpusError(
                f"corpus {path} has no {split} clips for expert {expert!r} (categories "
                f"{list(categories)}); see chip.motion.split.HELDOUT_CLIPS and the "
                "corpus.yaml heldout lists"
            ) from e
        found = sorted({c for s in discover_sources(path) for f in s.files[:200] if (c := peek_category(f))})
        try:  # only reserved held-out clips of this expert: say so, and how to evaluate on them
            MotionLibrary(path, "cpu", categories=list(categories), split="real_heldout", progress=False)
            held = True
        except EmptyCorpusError:
            held = False
        if held:
            raise EmptyCorpusError(
                f"corpus {path}: every clip of expert {expert!r} there is a reserved held-out clip "
                "(chip.motion.split), never trained on; evaluate them with split=real_heldout"
            ) from e
        raise EmptyCorpusError(
            f"corpus {path} has no clips for expert {expert!r} (categories {list(categories)}); "
            f"categories present: {found}"
        ) from e


def env_config(cfg: DictConfig) -> TrackingEnvConfig:
    """The typed env config from the Hydra node ``cfg.env``."""
    return typed_config(TrackingEnvConfig, cfg.env)


def _get(d: dict, dotted: str):
    for key in dotted.split("."):
        d = d.get(key, {}) if isinstance(d, dict) else {}
    return d if d != {} else None


def check_compatible(ckpt: dict, run_config: dict, schema: dict, path: str) -> None:
    """Raise ``CheckpointError`` if the checkpoint's expert, network or observation schema differs."""
    saved = ckpt.get("config", {})
    diffs = [
        f"{f}: checkpoint {_get(saved, f)!r} vs this run {_get(run_config, f)!r}"
        for f in NETWORK_FIELDS
        if _get(saved, f) != _get(run_config, f)
    ]
    if (why := schema_mismatch(ckpt.get("obs_schema"), schema)) is not None:
        diffs.append(f"observation schema: {why}")
    if diffs:
        raise CheckpointError(
            f"checkpoint {path} was trained with a different config:\n  "
            + "\n  ".join(diffs)
            + f"\nit is a Stage-I '{saved.get('expert')}' checkpoint; pass expert={saved.get('expert')} "
            "(and the same env/ppo settings) or a checkpoint of this expert"
        )


# ------------------------------------------------------------------------------------------- train
def resumed_checkpoint(resume: str | None) -> dict | None:
    """The checkpoint of ``resume=`` (None without one), checked before the setup: a policy-only export or a
    critic-less (or optimizer-less) file is one line now, not a ``KeyError`` after the env is built."""
    if not resume:
        return None
    ckpt = load_checkpoint(resume, CHECKPOINT_KIND)
    if ckpt.get("policy_only"):
        raise CheckpointError(
            f"{resume} is a policy-only export (no critic/optimizer); resume from one of "
            f"{sorted(p.name for p in Path(resume).parent.glob('model_*.pt'))}"
        )
    require_state_dicts(ckpt, resume, ("actor_state_dict", "critic_state_dict", "optimizer_state_dict"))
    return ckpt


def train(cfg: DictConfig) -> Path:
    """Train (or resume) one Stage-I expert; returns the last checkpoint path.

    The run dir is ``run_dir=`` if given, else the resumed checkpoint's directory, else a new timestamped one;
    it is locked for the run (``RunDirLock``); a fresh run (no ``resume=``) refuses one that already holds a run
    (``refuse_existing_run``). SIGINT and SIGTERM save the last finished iteration (if not
    already on disk; ``save_on_interrupt``), then raise ``TrainingInterrupted`` (the CLI exits 130 / 143). Under
    torchrun every rank trains (one env each) in one
    process group; only rank 0 locks and writes the run dir, the other ranks return None.
    """
    validate_train_config(cfg)
    expert_categories(cfg.expert)  # fail fast on a typo
    info = distributed.dist_info()
    device = training_device(cfg.device, info)
    cfg.num_envs = announce_setup("stage1", cfg, device, info, cfg.ppo.num_steps_per_env)[
        0
    ]  # num_envs=0 (auto) resolved
    ckpt = resumed_checkpoint(cfg.resume)
    run_dir = choose_run_dir(cfg.run_dir, cfg.resume if ckpt is not None else None, "stage1", cfg.expert)
    if info.is_main:
        check_writable_dir(run_dir, "run_dir")  # a file there, read-only: one line now, not at the first save
        if ckpt is None:
            refuse_existing_run(run_dir)  # a fresh run never mixes its files with another run's
        else:  # a resume never writes over newer checkpoints (of its run or of another run in run_dir)
            refuse_resume_overwrite(run_dir, cfg.resume, ckpt["iteration"])
    lock = RunDirLock(run_dir) if info.is_main else contextlib.nullcontext()
    # the stages' interrupt scheme (``GracefulInterrupt``): its own SIGINT handler also when the process started
    # with SIGINT ignored; an interrupt before the runner: nothing saved
    with distributed.process_group(device, info), GracefulInterrupt() as stop, lock:
        try:
            if info.is_main:
                if ckpt is None:  # again under the lock: a run started beside this one may have written since
                    refuse_existing_run(run_dir)
                else:
                    refuse_resume_overwrite(run_dir, cfg.resume, ckpt["iteration"])
                clean_stale_tmp(run_dir)
            return _train_locked(cfg, device, ckpt, run_dir if info.is_main else None, stop, info)
        except KeyboardInterrupt as e:
            raise TrainingInterrupted(signal_number(e), None) from None


def make_runner(
    cfg: DictConfig, device: str, ckpt: dict | None, log_dir: Path | None, info: distributed.DistInfo | None = None
) -> ChipRunner:
    """This rank's env (``cfg.num_envs`` worlds, seed ``cfg.seed + rank``) and runner, restored from ``ckpt``.

    The mini-batch count is computed for all ranks' envs together, so N ranks take the same gradient steps on
    the same global batch as one process with N·``num_envs`` envs. ``log_dir=None``: no files (ranks > 0).
    """
    info = distributed.dist_info() if info is None else info
    train_cfg = runner_config(cfg, info)
    seed = distributed.seed_for_rank(cfg.seed, info)
    torch.manual_seed(seed)
    run_config = OmegaConf.to_container(cfg, resolve=True)
    lib = load_library(cfg.corpus, cfg.expert, device, split=cfg.split)  # validated: always "train"
    env = TrackingEnv(env_config(cfg), lib, num_envs=cfg.num_envs, device=device, seed=seed)
    if ckpt is not None:
        check_compatible(ckpt, run_config, env.obs_schema, cfg.resume)
    runner = ChipRunner(
        env,
        train_cfg,
        None if log_dir is None else str(log_dir),
        device,
        run_config,
        cfg.keep_checkpoints,
        cfg.log_git_diff,
    )
    if ckpt is not None:
        restore_runner(runner, ckpt, cfg, seed, info)
    return runner


def runner_config(cfg: DictConfig, info: distributed.DistInfo) -> dict:
    """rsl-rl's train config for all ranks' envs together; ``num_envs`` < 1 or a mini-batch count above one
    rank's samples is one ``ConfigError`` line."""
    if cfg.num_envs < 1:
        raise ConfigError(
            f"num_envs={cfg.num_envs}: 0 (auto) is resolved by train() (announce_setup); "
            "make_runner needs num_envs >= 1"
        )
    train_cfg = rsl_rl_config(cfg.ppo, cfg.num_envs * info.world_size, cfg.save_interval)
    per_rank = cfg.num_envs * cfg.ppo.num_steps_per_env
    if train_cfg["algorithm"]["num_mini_batches"] > per_rank:
        raise ConfigError(
            f"ppo.minibatch_size={cfg.ppo.minibatch_size} is split over WORLD_SIZE={info.world_size} ranks: each "
            f"rank's {per_rank} samples would make {train_cfg['algorithm']['num_mini_batches']} empty mini-batches; "
            f"use ppo.minibatch_size >= {info.world_size}"
        )
    return train_cfg


def restore_runner(runner: ChipRunner, ckpt: dict, cfg: DictConfig, seed: int, info: distributed.DistInfo) -> None:
    """Every rank loads the same file (rank 0's weights; a swapped or resized tensor: one line), the optimizer
    state is checked, and the random streams continue where the checkpoint's run left them (rank 0's; other
    ranks: reseeded from (seed + rank, iteration)), never restarting at the seed."""
    try:
        runner.load_checkpoint(ckpt, cfg.ppo.learning_rate)
    except (RuntimeError, ValueError) as e:
        raise weights_mismatch(cfg.resume, e) from e
    check_optimizer_state(runner.alg.optimizer, cfg.resume)
    rng = ckpt.get("rng_state") if info.rank == 0 else None
    restore_rng_state(rng, seed, int(ckpt["iteration"]), runner.env.unwrapped.generator)


def _train_locked(
    cfg: DictConfig,
    device: str,
    ckpt: dict | None,
    run_dir: Path | None,
    stop: GracefulInterrupt,
    info: distributed.DistInfo,
) -> Path | None:
    runner = make_runner(cfg, device, ckpt, run_dir, info)
    env = runner.env.unwrapped
    if info.is_main:
        it, resumed = runner.current_learning_iteration, str(cfg.resume) if cfg.resume else None
        if ckpt is not None:
            print(f"[stage1] resumed {cfg.resume} at iteration {it}")
        record_config(run_dir, runner.run_config, it, resumed, "stage1")
        ranks = f" x {info.world_size} ranks" if info.is_distributed else ""
        print(
            f"[stage1] expert={cfg.expert} clips={env.lib.num_clips} envs={cfg.num_envs}{ranks} "
            f"device={device} obs={ {g: s['size'] for g, s in env.obs_schema.items()} } run_dir={run_dir}"
        )
        compiles = " (a fresh GPU host compiles its kernels first, ~1-2 min)" if device.startswith("cuda") else ""
        print(
            f"[stage1] collecting the first rollout{compiles}; then one report per iteration with its ETA", flush=True
        )
    start = time.time()
    try:
        runner.learn(num_learning_iterations=cfg.max_iterations)
    except KeyboardInterrupt as e:  # Ctrl-C / SIGTERM (preemption): keep what was learned so far
        stop.restore()  # a second signal during the save takes the previous behaviour; the write is atomic
        if not info.is_main:  # rank 0 saves (all ranks hold the same weights)
            raise TrainingInterrupted(signal_number(e), None) from None
        path = save_on_interrupt(runner, run_dir, cfg.resume)
        if runner.logger.writer is not None:
            runner.logger.writer.flush()
        raise TrainingInterrupted(signal_number(e), path) from None
    if info.is_main:
        print(f"[stage1] done in {time.time() - start:.1f}s; checkpoint {runner.last_checkpoint}")
    return runner.last_checkpoint


def save_on_interrupt(runner: ChipRunner, run_dir: Path, resumed_from: str | None) -> Path | None:
    """Save the last *finished* iteration (``runner.snapshot``) after an interrupt; returns its checkpoint.

    Never the live state (mid-rollout normalisers, mid-update weights), never a clean checkpoint replaced:
    if that iteration is already on disk nothing is written, and before the first iteration finished nothing is.
    """
    snap = runner.snapshot
    pending = snap.unsaved()
    if pending is not None:
        it, state = pending
        path = runner.write_checkpoint(run_dir / f"model_{it}.pt", it, state)
        print(f"[stage1] interrupted after iteration {it}; saved {path}")
        return path
    if snap.iteration is None:
        kept = f"; the run's last checkpoint is still {resumed_from}" if resumed_from else ""
        print(f"[stage1] interrupted before iteration {runner._next_iteration} finished; nothing saved{kept}")
        return Path(resumed_from) if resumed_from else None
    print(
        f"[stage1] interrupted after iteration {snap.iteration}; saved {snap.saved_path} (already on disk; "
        "nothing new written)"
    )
    return snap.saved_path


# ------------------------------------------------------------------------------------------- evaluate
def check_eval_outputs(out: Path, video: Path | None) -> None:
    """Refuse (one line) an eval output that would replace a file of another kind or cannot be written."""
    refuse_to_replace(out, EVAL_KIND, "eval output")
    check_writable_dir(out.parent, "eval output directory")
    if video is not None:
        for path in (video, video.with_suffix(".gif")):  # MP4, or the GIF fallback next to it (chip.eval.video)
            refuse_to_replace(path, VIDEO_KIND, "video_path")
        check_writable_dir(video.parent, "video directory")


def eval_outputs(cfg: DictConfig) -> tuple[Path, Path | None]:
    """The report (``eval_<expert>[_<split>].json``) and video paths, refused before the rollout if they would
    replace a file this command did not write; a held-out eval never replaces the train-clip report."""
    ckpt_dir = Path(cfg.checkpoint).resolve().parent
    tag = "" if cfg.split == "train" else f"_{cfg.split}"
    out = Path(cfg.output) if cfg.output else ckpt_dir / f"eval_{cfg.expert}{tag}.json"
    video = (Path(cfg.video_path) if cfg.video_path else ckpt_dir / f"eval_{cfg.expert}.mp4") if cfg.video else None
    check_eval_outputs(out, video)
    return out, video


def eval_env(cfg: DictConfig, ckpt: dict, lib, num_episodes: int, device: str) -> TrackingEnv:
    """The checkpoint's own env (its saved config; episodes end by the evaluation), its schema checked."""
    env_cfg = typed_config(TrackingEnvConfig, ckpt["config"]["env"])
    env_cfg.episode_length_s = cfg.horizon_s + 1.0  # the evaluation ends episodes itself
    env = TrackingEnv(env_cfg, lib, num_envs=min(cfg.num_envs, num_episodes), device=device, seed=cfg.seed)
    if (why := schema_mismatch(ckpt.get("obs_schema"), env.obs_schema)) is not None:
        raise CheckpointError(
            f"checkpoint {cfg.checkpoint}: observation schema does not match this env: {why} "
            "(different env.obs_objects or code version)"
        )
    return env


def evaluate(cfg: DictConfig) -> dict:
    """Roll out the checkpoint's policy over the expert's clips; writes and returns the metrics JSON."""
    from chip.eval.tracking import evaluate_tracking, write_report
    from chip.policies import Policy

    if not cfg.checkpoint:
        raise ValueError("eval needs checkpoint=PATH (a model_*.pt written by scripts/train.py)")
    validate_eval_config(cfg)
    expert_categories(cfg.expert)
    out, video = eval_outputs(cfg)
    device = training_device(cfg.device)
    ckpt = load_checkpoint(cfg.checkpoint, CHECKPOINT_KIND, map_location=device)
    saved = ckpt["config"]
    if saved.get("expert") != cfg.expert:
        raise CheckpointError(
            f"checkpoint {cfg.checkpoint} is a Stage-I '{saved.get('expert')}' expert, not "
            f"'{cfg.expert}'; pass expert={saved.get('expert')}"
        )
    corpus = cfg.corpus or saved.get("corpus")
    lib = load_library(corpus, cfg.expert, device, cfg.split)
    num_episodes = cfg.num_episodes or lib.num_clips
    env = eval_env(cfg, ckpt, lib, num_episodes, device)
    policy = Policy.from_checkpoint(cfg.checkpoint, device)
    report = evaluate_tracking(
        env, policy, num_episodes, cfg.horizon_s, video_path=video, video_size=(cfg.video_width, cfg.video_height)
    )
    report = {
        "kind": EVAL_KIND,
        **report,
        "expert": cfg.expert,
        "checkpoint": str(cfg.checkpoint),
        "iteration": ckpt["iteration"],
        "corpus": str(corpus),
        "split": cfg.split,
        "clips": list(lib.clip_names),
        "device": device,
    }
    write_report(out, report)
    print(f"[stage1] eval written to {out}")
    return report


# the public functions (scripts use these, never the rest): the stage's commands, its runner and rsl-rl config,
# its library and the checkpoint observation-schema check
__all__ = [
    "CHECKPOINT_KIND",
    "ChipRunner",
    "evaluate",
    "load_library",
    "make_runner",
    "rsl_rl_config",
    "schema_mismatch",
    "train",
]
