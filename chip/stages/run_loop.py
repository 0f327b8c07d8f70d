"""The run loop of Stages II and III (Stage I: rsl-rl's ``OnPolicyRunner``, ``chip.stages.stage1.ChipRunner``).

``RunLoop`` owns what a training run does around its algorithm, as rsl-rl's runner does: the run-dir choice
(``run_dir=``, else the resumed checkpoint's directory, else ``runs/<stage>/.../<timestamp>``), the refusals before
anything is built and again under the lock (a fresh run never mixes its files with another run's; a resume never
writes over newer checkpoints), the ``config.yaml`` record, TensorBoard, the per-iteration line with its ETA,
the checkpoint cadence, the stop on non-finite values and interrupts (``GracefulInterrupt``: an interrupt
saves the last finished iteration, never a half-updated one, then raises ``TrainingInterrupted``).

A stage hands ``learn`` four callables: ``collect(it)`` (one rollout; its logs), ``update(it)`` (the
algorithm's update; its statistics), ``extra(it, collect_s, update_s)`` (more statistics) and ``save(path, it)``.
"""

from __future__ import annotations

import datetime
import time
from collections.abc import Callable
from pathlib import Path

from chip import REPO_ROOT, repo_path
from chip.stages.run_control import (
    GracefulInterrupt,
    IterationReport,
    TrainingInterrupted,
    check_finite,
    record_config,
    signal_number,
)
from chip.utils.checkpoint import (
    RunDirLock,
    check_writable_dir,
    clean_stale_tmp,
    refuse_existing_run,
    refuse_resume_overwrite,
)


def choose_run_dir(run_dir: str | None, resume: str | None, *parts: str) -> Path:
    """``run_dir=`` if given, else the resumed checkpoint's directory, else ``runs/<parts...>/<timestamp>``."""
    if run_dir:
        return Path(run_dir)
    if resume:
        return repo_path(resume).resolve().parent
    return REPO_ROOT.joinpath("runs", *parts, datetime.datetime.now().strftime("%Y%m%d_%H%M%S"))


class RunLoop:
    """One Stage-II/III training run in ``run_dir``: constructed before anything is built (the refusals and the
    writability check come first), ``resumed`` after the algorithm holds the checkpoint's state, ``learn``."""

    def __init__(
        self,
        stage: str,
        run_dir: Path,
        run_config: dict,
        resume: str | None,
        ckpt: dict | None,
        refuse_existing=refuse_existing_run,
    ) -> None:
        self.stage, self.run_dir, self.run_config = stage, Path(run_dir), run_config
        self._refuse_existing = refuse_existing  # the stage's name for it (a test races it there)
        self.resume = str(resume) if ckpt is not None and resume else None
        self.resumed_iteration = None if ckpt is None else int(ckpt["iteration"])
        self.start = 0 if ckpt is None else self.resumed_iteration + 1
        check_writable_dir(self.run_dir, "run_dir")  # a file there, read-only: one line now, not at the first save
        self.refuse_conflicts()

    def refuse_conflicts(self) -> None:
        """A fresh run never mixes its files with another run's; a resume never writes over newer checkpoints (of
        its run or of another run in ``run_dir``)."""
        if self.resume is None:
            self._refuse_existing(self.run_dir)
        else:
            refuse_resume_overwrite(self.run_dir, self.resume, self.resumed_iteration)

    def resumed(self, optimizer, learning_rate: float) -> None:
        """After the checkpoint's optimizer state is loaded: a constant lr, this run's ``learning_rate`` applies."""
        for group in optimizer.param_groups:
            group["lr"] = float(learning_rate)
        print(f"[{self.stage}] resumed {self.resume} at iteration {self.start}")

    def learn(
        self,
        iterations: int,
        save_interval: int,
        steps_per_iteration: int,
        collect: Callable[[int], dict],
        update: Callable[[int], dict],
        save: Callable[[Path, int], Path],
        extra: Callable[[int, float, float], dict] | None = None,
        keys: tuple[str, ...] = (),
    ) -> Path | None:
        """Run ``iterations`` iterations from ``self.start``; returns the last checkpoint written. TensorBoard:
        the update's statistics (plus ``extra`` and ``env_steps_per_s``) as ``<Stage>/<name>``, the rollout's logs
        under their own names; the iteration line shows ``keys`` of both."""
        start = self.start
        with RunDirLock(self.run_dir), GracefulInterrupt() as stop:
            report = self.open_run(iterations)
            path, saved, self.done = None, None, start - 1  # done: the last iteration whose update completed
            print(f"[{self.stage}] collecting the first rollout; then one line per iteration with its ETA", flush=True)
            try:
                for it in range(start, start + iterations):
                    stats, logs = self.iteration(it, stop, collect, update, extra, steps_per_iteration, path)
                    self.write_scalars(it, stats, logs)
                    report.print(it, {**stats, **logs}, keys)
                    if (it + 1) % save_interval == 0 or it + 1 == start + iterations:
                        with stop.critical():
                            path, saved = save(self.run_dir / f"model_{it}.pt", it), it
            except KeyboardInterrupt as e:  # Ctrl-C / SIGTERM: keep the last finished iteration
                stop.restore()  # a second signal during the save takes the previous behaviour; the write is atomic
                if self.done >= start and saved != self.done:
                    path = save(self.run_dir / f"model_{self.done}.pt", self.done)
                self.interrupted(e, path, self.done)
            finally:
                self.writer.close()
        return path

    def iteration(self, it: int, stop: GracefulInterrupt, collect, update, extra, steps_per_iteration: int, path):
        """One rollout, then the update; the update and the counter advance (``self.done``) are one critical block
        (an interrupt during the rollout drops that partial rollout). Returns (statistics, rollout logs)."""
        t = time.time()
        logs = collect(it)
        collect_s, t = time.time() - t, time.time()
        with stop.critical():
            stats = update(it)
            check_finite(stats, it, self.stage, path)
            self.done = it
        stats.update(extra(it, collect_s, time.time() - t) if extra else {})
        stats["env_steps_per_s"] = steps_per_iteration / max(collect_s, 1e-9)
        return stats, logs

    def open_run(self, iterations: int) -> IterationReport:
        """Under the lock: the refusals again (a run started beside this one may have written since), stale
        temporary files removed, ``config.yaml`` recorded, the TensorBoard writer opened; the iteration line."""
        from torch.utils.tensorboard import SummaryWriter

        self.refuse_conflicts()
        clean_stale_tmp(self.run_dir)
        record_config(self.run_dir, self.run_config, self.start, self.resume, self.stage)
        self.writer = SummaryWriter(str(self.run_dir))
        return IterationReport(self.stage, self.start, iterations)

    def interrupted(self, e: KeyboardInterrupt, path: Path | None, done: int) -> None:
        """After an interrupt's save: the line naming the last finished iteration, ``TrainingInterrupted``."""
        self.writer.flush()
        print(f"[{self.stage}] interrupted after iteration {done}; saved {path}")
        raise TrainingInterrupted(signal_number(e), path) from None

    def write_scalars(self, it: int, stats: dict[str, float], logs: dict[str, float]) -> None:
        """TensorBoard: ``stats`` as ``<Stage>/<name>``, ``logs`` under their own names."""
        tag = self.stage.capitalize()
        for k, v in {**{f"{tag}/{k}": v for k, v in stats.items()}, **logs}.items():
            self.writer.add_scalar(k, v, it)
