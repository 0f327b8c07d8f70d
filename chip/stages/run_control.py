"""What the stages share: device choice, the errors the CLIs print as one line, the run's ``config.yaml`` and its
history, the interrupted-training exception; for Stage II and III training loops also the setup line, per-iteration
reports with an ETA, interrupts that
never lose (or mislabel) a finished iteration, and the stop on non-finite losses.

Interrupts: inside ``GracefulInterrupt`` SIGINT and SIGTERM raise ``KeyboardInterrupt`` (with ``signum``) at
once (a rollout in progress is dropped), except inside ``critical()`` — the model update plus the advance of the
"last finished iteration" counter, and checkpoint writes — where the signal is held and raised when the block
ends. So the counter always names the last iteration whose update completed, and the weights saved under it
are exactly that iteration's (the race between an iteration's end and the counter's advance cannot happen).
"""

from __future__ import annotations

import contextlib
import datetime
import math
import signal
import threading
import time
from pathlib import Path

import torch
import yaml

from chip.motion.clip import MotionFormatError
from chip.motion.library import CorpusError
from chip.utils import distributed
from chip.utils.checkpoint import (
    CheckpointError,
    OutputExists,
    RunDirLocked,
    WriteFailed,
    atomic_write_text,
)
from chip.utils.config import ConfigError


class NonFiniteLoss(RuntimeError):
    """A training loss or statistic became NaN/inf; training stopped without saving it."""


USER_ERRORS = (
    CheckpointError,
    ConfigError,
    CorpusError,
    MotionFormatError,
    RunDirLocked,
    FileNotFoundError,
    distributed.DistributedError,
    OutputExists,
    WriteFailed,
    NonFiniteLoss,
)


def training_device(device: str, info: distributed.DistInfo | None = None) -> str:
    """The device a stage trains or evaluates on: 'auto' → 'cuda:LOCAL_RANK' if available else 'cpu', 'cuda' →
    'cuda:LOCAL_RANK' (LOCAL_RANK: 0 outside torchrun); other values are validated by the sim layer
    (``chip.sim.resolve_device``, which maps a device string for one simulator); a bad value is a ``ConfigError``
    naming the field."""
    from chip.sim import resolve_device as sim_resolve

    try:
        if device != "auto":
            sim_resolve(device)  # its errors (unknown string, no CUDA) name the value as passed
        return sim_resolve(distributed.device_for_rank(device, info))
    except ValueError as e:
        raise ConfigError(f"field 'device': {e}") from None


class TrainingInterrupted(Exception):
    """Training stopped by SIGINT/SIGTERM; ``checkpoint``: the last finished iteration's (None if none finished
    and nothing was resumed); ``exit_code`` is 128 + signal (130/143)."""

    def __init__(self, signum: int, checkpoint: Path | None) -> None:
        self.signum, self.checkpoint, self.exit_code = signum, checkpoint, 128 + signum
        saved = f"checkpoint {checkpoint}" if checkpoint else "no checkpoint written"
        super().__init__(f"training interrupted by {signal.Signals(signum).name}; {saved}")


def record_config(run_dir: Path, run_config: dict, start_iteration: int, resumed_from: str | None, stage: str) -> None:
    """Write ``config.yaml`` (this invocation) and append it to ``config_history.yaml`` (one entry per start);
    ``stage``: the prefix of the line that says an unreadable history was kept aside."""
    hist_path, cfg_path = run_dir / "config_history.yaml", run_dir / "config.yaml"
    history = []
    if hist_path.is_file():
        try:
            history = yaml.safe_load(hist_path.read_text())
            assert isinstance(history, list)
        except Exception:  # noqa: BLE001 - keep the unreadable file aside, start a new history
            hist_path.replace(hist_path.with_name(hist_path.name + ".unreadable"))
            print(f"[{stage}] {hist_path} was unreadable; kept as {hist_path.name}.unreadable")
            history = []
    elif cfg_path.is_file():  # a run dir from before the history existed: keep its config as the first entry
        history = [
            {
                "started": None,
                "start_iteration": None,
                "resumed_from": None,
                "config": yaml.safe_load(cfg_path.read_text()),
            }
        ]
    history.append(
        {
            "started": datetime.datetime.now().isoformat(timespec="seconds"),
            "start_iteration": start_iteration,
            "resumed_from": resumed_from,
            "config": run_config,
        }
    )
    atomic_write_text(hist_path, yaml.safe_dump(history, sort_keys=False))
    atomic_write_text(cfg_path, yaml.safe_dump(run_config, sort_keys=False))


class _Interrupted(KeyboardInterrupt):
    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class GracefulInterrupt:
    """Context manager: SIGINT/SIGTERM → ``KeyboardInterrupt`` with ``signum``; held inside ``critical()``.

    Handlers are installed only on the main thread and restored on exit (and by ``restore()``, so that a second
    signal during the final save takes the previous behaviour)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self._prev: dict[int, object] = {}
        self._depth, self._pending = 0, None

    def _handler(self, signum, frame) -> None:
        if self._depth > 0:
            self._pending = signum
            return
        raise _Interrupted(signum)

    def __enter__(self) -> GracefulInterrupt:
        if threading.current_thread() is threading.main_thread():
            self._prev = {s: signal.signal(s, self._handler) for s in self.SIGNALS}
        return self

    def restore(self) -> None:
        for s, h in self._prev.items():
            signal.signal(s, h)
        self._prev = {}

    def __exit__(self, *exc) -> None:
        self.restore()

    @contextlib.contextmanager
    def critical(self):
        """A block a signal must not cut: the signal is raised when the (outermost) block ends."""
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
        if self._depth == 0 and self._pending is not None:
            signum, self._pending = self._pending, None
            raise _Interrupted(signum)


def signal_number(e: BaseException) -> int:
    return getattr(e, "signum", signal.SIGINT)


CPU_NUM_ENVS, CUDA_NUM_ENVS = 64, 4096  # num_envs=0 (auto)
# memory per env of a Stage-I run (sim + env buffers + rollout storage at ppo.num_steps_per_env=24), measured on
# the CPU (C MuJoCo, trashcan): peak RSS 674 MiB at 64 envs, 1448 MiB at 1024 -> 0.8 MiB per env. A lower bound
# on CUDA (MuJoCo-Warp keeps contact/constraint buffers per world too) and for Stage II (teachers, student and
# prior come on top); used only to refuse num_envs far beyond what fits.
MIB_PER_ENV = 0.8


def available_memory_bytes(device: str) -> int | None:
    """Free memory of ``device`` (CUDA: ``mem_get_info``; CPU: MemAvailable of /proc/meminfo); None if unknown."""
    try:
        if device.startswith("cuda"):
            return int(torch.cuda.mem_get_info(torch.device(device))[0])
        with open("/proc/meminfo") as f:
            info = dict(line.split(":", 1) for line in f)
        return int(info["MemAvailable"].split()[0]) * 1024
    except Exception:  # noqa: BLE001 - no estimate is no refusal
        return None


def check_memory(num_envs: int, num_steps_per_env: int, device: str, available: int | None = None) -> None:
    """``ConfigError`` up front when ``num_envs`` needs more memory than ``device`` has free (``MIB_PER_ENV``)."""
    available = available_memory_bytes(device) if available is None else available
    if available is None:
        return
    per_env = MIB_PER_ENV * 2**20 * max(1.0, num_steps_per_env / 24)
    need = num_envs * per_env
    if need > available:
        raise ConfigError(
            f"field 'num_envs': {num_envs} envs need about {need / 2**30:.1f} GiB on {device} "
            f"(~{per_env / 2**20:.1f} MiB per env, measured) but {available / 2**30:.1f} GiB are free; "
            f"use num_envs <= {int(available / per_env + 1e-6)}"
        )


def announce_setup(prefix: str, cfg, device: str, info=None, num_steps_per_env: int | None = None) -> tuple[int, str]:
    """Resolve ``num_envs=0`` (auto: 4096 on CUDA, 64 on the CPU; ``cfg`` stays as it is), refuse a ``num_envs``
    far beyond the free memory (``check_memory`` for a rollout of ``num_steps_per_env`` steps; None: not
    checked) and print (``info`` None or rank 0) one line ``[prefix] device=… · sim backend=… ·
    num_envs=…`` with the reason for each; returns (num_envs, the line)."""
    from chip.sim.backends import BACKENDS, resolve_backend

    if cfg.env.sim_backend not in BACKENDS:  # the same line as the stages' config checks (``check_choice``)
        raise ConfigError(f"field 'env.sim_backend': expected one of {list(BACKENDS)}, got {cfg.env.sim_backend!r}")
    why_device = (
        "requested"
        if cfg.device not in ("auto", None)
        else ("auto: CUDA available" if device.startswith("cuda") else "auto: no CUDA device")
    )
    try:
        backend, why_backend = resolve_backend(cfg.env.sim_backend, "cpu" if device == "cpu" else device)
    except ValueError as e:  # e.g. sim_backend=mujoco on CUDA
        raise ConfigError(f"field 'env.sim_backend': {e}") from None
    num_envs = int(cfg.num_envs)
    if num_envs == 0:
        num_envs = CPU_NUM_ENVS if device == "cpu" else CUDA_NUM_ENVS
        why_envs = f"auto for {'the CPU' if device == 'cpu' else 'CUDA'}; num_envs=N overrides"
    else:
        why_envs = "requested"
    if num_steps_per_env is not None:
        check_memory(num_envs, num_steps_per_env, device)
    line = (
        f"[{prefix}] device={device} ({why_device}) · sim backend={backend} ({why_backend}) · "
        f"num_envs={num_envs} ({why_envs})"
    )
    if info is None or info.is_main:
        print(line, flush=True)
    return num_envs, line


def format_duration(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class IterationReport:
    """One line per finished iteration: ``[prefix] it k/n · x s/it · ETA h:mm:ss · key=value ...``."""

    def __init__(self, prefix: str, start: int, count: int) -> None:
        self.prefix, self.start, self.count = prefix, start, count
        self.t0 = time.time()

    def line(self, it: int, stats: dict[str, float], keys: tuple[str, ...]) -> str:
        done = it - self.start + 1
        per_it = (time.time() - self.t0) / max(done, 1)
        vals = " ".join(f"{k}={stats[k]:.4g}" for k in keys if k in stats)
        return (
            f"[{self.prefix}] it {done}/{self.count} (iteration {it}) · {per_it:.2f} s/it · "
            f"ETA {format_duration(per_it * (self.count - done))} · {vals}"
        )

    def print(self, it: int, stats: dict[str, float], keys: tuple[str, ...]) -> None:
        print(self.line(it, stats, keys), flush=True)


def check_finite(stats: dict[str, float], iteration: int, stage: str, last_checkpoint) -> None:
    """Raise ``NonFiniteLoss`` naming the iteration and the bad entries when any value is NaN/inf."""
    bad = {k: v for k, v in stats.items() if not math.isfinite(v)}
    if bad:
        raise NonFiniteLoss(
            f"{stage}: non-finite training values in iteration {iteration}: {bad}; stopped without "
            f"saving it (last checkpoint: {last_checkpoint})"
        )
