"""Issue 29 §2: resumes never overwrite newer checkpoints (of their run or another run's), continue the counters,
the random streams and a changed ``ppo.learning_rate=``; a stale run-dir lock is taken over by one process only.

Tiny CPU runs (2 envs, 4 steps, one 16-unit layer); the refusals go through the real command line."""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from chip import CONFIGS_DIR
from chip.motion.synthetic import write_synthetic_corpus
from chip.stages import run
from chip.stages.config import register_configs
from chip.stages.stage1 import CHECKPOINT_KIND, make_runner
from chip.utils import checkpoint as ckpt_mod
from chip.utils.checkpoint import (
    OutputExists,
    RunDirLock,
    RunDirLocked,
    load_checkpoint,
    refuse_resume_overwrite,
)
from tests.cli import run_script

register_configs()
TINY = [
    "stage=1",
    "expert=trashcan",
    "num_envs=2",
    "device=cpu",
    "ppo.num_steps_per_env=4",
    "ppo.hidden_dims=[16]",
    "log_git_diff=false",
]


def config(name: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    return write_synthetic_corpus(tmp_path_factory.mktemp("corpus"), ("trashcan",), 1, 1.0)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory, corpus) -> tuple[Path, Path]:
    """Run A (model_0, model_1) and run B (model_0, model_1), each 2 iterations saved every iteration."""
    root = tmp_path_factory.mktemp("runs")
    for name in ("A", "B"):
        run(
            config(
                "train",
                *TINY,
                f"corpus={corpus}",
                f"run_dir={root / name}",
                "max_iterations=2",
                "save_interval=1",
                f"seed={ord(name)}",
            ),
            "train",
        )
    return root / "A", root / "B"


def _snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


# ------------------------------------------------------------------------------------------- never overwrite
def test_a_resume_never_overwrites_newer_checkpoints_of_its_run_or_another(two_runs, corpus):
    a, b = two_runs
    before = {d: _snapshot(d) for d in (a, b)}
    common = [*TINY, f"corpus={corpus}", "max_iterations=1", "save_interval=1"]
    cases = [
        ([f"resume={a / 'model_0.pt'}"], a, "its run has newer checkpoints (model_1.pt)"),  # its own run
        ([f"resume={a / 'model_0.pt'}", f"run_dir={b}"], b, "holds newer checkpoints (model_1.pt)"),  # another's
    ]
    for extra, target, message in cases:
        out = run_script("train.py", *common, *extra, full_error=False)
        assert out.returncode == 1, out.stdout[-2000:] + out.stderr[-2000:]
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], out.stderr
        assert f"resume from model_1.pt of {target}" in lines[0]
    assert {d: _snapshot(d) for d in (a, b)} == before  # not a byte changed, nothing added
    # the newest checkpoint of a run resumes into it; an older one branches into an empty run_dir
    refuse_resume_overwrite(a, a / "model_1.pt", 1)
    refuse_resume_overwrite(a.parent / "empty", a / "model_0.pt", 0)
    with pytest.raises(OutputExists, match="model_1.pt"):
        refuse_resume_overwrite(b, a / "model_0.pt", 0)


def test_the_overwrite_check_is_repeated_under_the_lock(two_runs, corpus, monkeypatch, tmp_path):
    """A checkpoint landing in run_dir between the first check and the lock is not overwritten either."""
    a, _ = two_runs
    target = tmp_path / "branch"
    planted = target / "model_1.pt"
    real, calls = ckpt_mod.RunDirLock.acquire, []

    def acquire(self):  # another process saves model_1.pt just before this run takes the lock
        calls.append(1)
        planted.parent.mkdir(parents=True, exist_ok=True)
        planted.write_bytes((a / "model_1.pt").read_bytes())
        return real(self)

    monkeypatch.setattr(ckpt_mod.RunDirLock, "acquire", acquire)
    with pytest.raises(OutputExists, match="newer checkpoints"):
        run(
            config(
                "train",
                *TINY,
                f"corpus={corpus}",
                f"resume={a / 'model_0.pt'}",
                f"run_dir={target}",
                "max_iterations=1",
                "save_interval=1",
            ),
            "train",
        )
    assert calls and planted.read_bytes() == (a / "model_1.pt").read_bytes()


# ------------------------------------------------------------------------------------------- continue, not restart
def test_a_resume_continues_the_step_counter_and_the_random_streams(two_runs, corpus, tmp_path):
    a, _ = two_runs
    first = load_checkpoint(a / "model_1.pt", CHECKPOINT_KIND)
    assert first["elapsed_steps"] == 2 * 2 * 4  # 2 iterations x 2 envs x 4 steps
    assert "rng_state" in first
    run(
        config(
            "train",
            *TINY,
            f"corpus={corpus}",
            f"resume={a / 'model_1.pt'}",
            f"run_dir={tmp_path / 'c'}",
            "max_iterations=2",
            "save_interval=1",
        ),
        "train",
    )
    resumed = load_checkpoint(tmp_path / "c" / "model_3.pt", CHECKPOINT_KIND)
    assert resumed["elapsed_steps"] == 4 * 2 * 4  # 4 iterations in all, not 2
    assert load_checkpoint(tmp_path / "c" / "policy.pt", CHECKPOINT_KIND)["elapsed_steps"] == 4 * 2 * 4

    # the resumed runner draws on from the checkpoint's streams (torch's and the env's), not from the seed
    cfg = config("train", *TINY, f"corpus={corpus}", f"resume={a / 'model_1.pt'}", f"seed={ord('A')}")
    runner = make_runner(cfg, "cpu", first, None)
    assert torch.equal(torch.get_rng_state(), first["rng_state"]["torch"])
    assert torch.equal(runner.env.unwrapped.generator.get_state(), first["rng_state"]["generators"][0])
    make_runner(config("train", *TINY, f"corpus={corpus}", f"seed={ord('A')}"), "cpu", None, None)
    assert not torch.equal(torch.get_rng_state(), first["rng_state"]["torch"])  # what a restart at the seed gives


def test_a_changed_learning_rate_is_applied_on_resume(two_runs, corpus, tmp_path):
    a, _ = two_runs
    first = load_checkpoint(a / "model_1.pt", CHECKPOINT_KIND)
    base = [*TINY, f"corpus={corpus}", f"resume={a / 'model_1.pt'}"]
    same = make_runner(config("train", *base), "cpu", first, None)  # unchanged: the checkpoint's (adapted) lr
    assert same.alg.learning_rate == pytest.approx(first["learning_rate"])
    changed = make_runner(config("train", *base, "ppo.learning_rate=0.0003"), "cpu", first, None)
    assert changed.alg.learning_rate == 0.0003
    assert all(g["lr"] == 0.0003 for g in changed.alg.optimizer.param_groups)
    run(
        config(
            "train",
            *base,
            "ppo.learning_rate=0.0003",
            "ppo.schedule=fixed",
            f"run_dir={tmp_path / 'd'}",
            "max_iterations=1",
        ),
        "train",
    )
    resumed = load_checkpoint(tmp_path / "d" / "model_2.pt", CHECKPOINT_KIND)
    assert resumed["learning_rate"] == 0.0003 and resumed["config"]["ppo"]["learning_rate"] == 0.0003
    assert all(g["lr"] == 0.0003 for g in resumed["optimizer_state_dict"]["param_groups"])


# ------------------------------------------------------------------------------------------- stale lock race
def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _race(run_dir: str, start_at: float, results) -> None:
    real = ckpt_mod.pid_alive

    def slow_pid_alive(pid: int) -> bool:  # widen the window between seeing the stale lock and acting on it
        time.sleep(0.2)
        return real(pid)

    ckpt_mod.pid_alive = slow_pid_alive
    time.sleep(max(0.0, start_at - time.time()))
    try:
        lock = RunDirLock(run_dir).acquire()
    except RunDirLocked:
        results.put("refused")
        return
    held = lock.path.read_text().split()[0] == str(os.getpid())
    results.put("held" if held else "held-but-not-in-file")
    time.sleep(1.5)  # hold it while the others try
    lock.release()


@pytest.mark.parametrize("attempt", range(2))
def test_a_stale_lock_is_taken_over_by_exactly_one_of_several_processes(tmp_path, attempt):
    (tmp_path / ".lock").write_text(f"{_dead_pid()} {os.uname().nodename}\n")
    ctx = multiprocessing.get_context("fork")
    results = ctx.Queue()
    start_at = time.time() + 0.5
    procs = [ctx.Process(target=_race, args=(str(tmp_path), start_at, results)) for _ in range(6)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
    got = sorted(results.get(timeout=5) for _ in procs)
    assert got == ["held"] + ["refused"] * 5, got
    assert not (tmp_path / ".lock").exists()
