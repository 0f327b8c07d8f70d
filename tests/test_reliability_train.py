"""Issue 9, training side: safe checkpoint loading, pruning only own checkpoints, run-dir lock, resume history
and ``run_dir``, SIGINT/SIGTERM save + exit codes, config validation before any work, git-diff logging switch."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir

from chip import CONFIGS_DIR, REPO_ROOT
from chip.motion.synthetic import write_synthetic_corpus
from chip.stages import run
from chip.stages.config import register_configs
from chip.stages.stage1 import CHECKPOINT_KIND, TrainingInterrupted
from chip.utils.checkpoint import (
    CheckpointError,
    IterationSnapshot,
    RunDirLock,
    RunDirLocked,
    clean_stale_tmp,
    load_checkpoint,
    prune_checkpoints,
    save_checkpoint,
)
from chip.utils.config import ConfigError

register_configs()
TINY = ["stage=1", "expert=trashcan", "num_envs=2", "device=cpu", "ppo.num_steps_per_env=4", "ppo.hidden_dims=[16]"]


def config(name: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    return write_synthetic_corpus(tmp_path_factory.mktemp("corpus"), ("trashcan",), 1, 1.0)


# ------------------------------------------------------------------------------------------- checkpoint files
class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_checkpoint_with_reduce_payload_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "model_1.pt"
    torch.save({"schema_version": 1, "kind": CHECKPOINT_KIND, "x": _Payload(marker)}, path)
    with pytest.raises(CheckpointError, match=f"checkpoint {path} is not readable as a weights-only checkpoint"):
        load_checkpoint(path, CHECKPOINT_KIND)
    assert not marker.exists()  # the payload never ran
    good = save_checkpoint(tmp_path / "ok.pt", {"w": torch.ones(2)}, {"expert": "trashcan"}, CHECKPOINT_KIND, 3)
    assert load_checkpoint(good, CHECKPOINT_KIND)["iteration"] == 3


def test_prune_touches_only_own_files_and_keeps_the_newest(tmp_path):
    foreign = [tmp_path / "model_99.pt", tmp_path / "model_best.pt"]
    own = [tmp_path / f"model_{i}.pt" for i in (5, 6, 7)]
    for p in foreign + own:
        p.write_bytes(b"x")
    assert prune_checkpoints(own, 2) == own[1:]
    assert all(p.exists() for p in foreign + own[1:]) and not own[0].exists()
    assert prune_checkpoints(own[2:], 1) == own[2:] and own[2].exists()


def test_run_dir_lock_live_and_stale(tmp_path):
    with RunDirLock(tmp_path):
        with pytest.raises(RunDirLocked, match=f"in use by process {os.getpid()}"):
            RunDirLock(tmp_path).acquire()
    assert not (tmp_path / ".lock").exists()  # released
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / ".lock").write_text(f"{holder.pid} {os.uname().nodename}\n")
        with pytest.raises(RunDirLocked, match=f"process {holder.pid}"):
            RunDirLock(tmp_path).acquire()
    finally:
        holder.kill()
        holder.wait()
    (tmp_path / ".lock").write_text(f"{_dead_pid()} {os.uname().nodename}\n")  # stale: taken over
    lock = RunDirLock(tmp_path).acquire()
    assert (tmp_path / ".lock").read_text().split()[0] == str(os.getpid())
    lock.release()


def test_stale_tmp_files_are_cleaned(tmp_path):
    dead = tmp_path / f".model_3.pt.{_dead_pid()}.tmp"
    live = tmp_path / f".model_4.pt.{os.getppid()}.tmp"
    other = tmp_path / ".notes.tmp"  # not ours (no pid): kept
    for p in (dead, live, other):
        p.write_bytes(b"x")
    assert clean_stale_tmp(tmp_path) == [dead]
    assert live.exists() and other.exists()


# ------------------------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    "override,field",
    [
        ("save_interval=0", "save_interval"),
        ("ppo.minibatch_size=0", "ppo.minibatch_size"),
        ("ppo.num_steps_per_env=0", "ppo.num_steps_per_env"),
        ("max_iterations=0", "max_iterations"),
        ("max_iterations=-3", "max_iterations"),
        ("env.episode_length_s=0", "env.episode_length_s"),
        ("env.episode_length_s=-1.5", "env.episode_length_s"),
    ],
)
def test_bad_train_config_is_refused_before_any_work(tmp_path, override, field):
    run_dir = tmp_path / "run"
    with pytest.raises(ConfigError, match=f"field '{field}': expected") as e:
        run(config("train", *TINY, f"corpus={tmp_path / 'no_corpus'}", f"run_dir={run_dir}", override), "train")
    assert "\n" not in str(e.value) and not run_dir.exists()


def test_bad_eval_horizon_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="field 'horizon_s': expected a finite number >= 1.0, got 0"):
        run(config("eval", "stage=1", "expert=trashcan", f"checkpoint={tmp_path / 'm.pt'}", "horizon_s=0"), "eval")


def test_locked_run_dir_refuses_a_second_training(tmp_path, corpus):
    with RunDirLock(tmp_path):
        with pytest.raises(RunDirLocked, match=f"{tmp_path / '.lock'}: run directory is in use by process"):
            run(config("train", *TINY, f"corpus={corpus}", f"run_dir={tmp_path}", "max_iterations=1"), "train")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written


# ------------------------------------------------------------------------------------------- training runs
def test_resume_keeps_foreign_checkpoints_history_and_honours_run_dir(tmp_path, corpus):
    r1, r2 = tmp_path / "r1", tmp_path / "r2"
    base = [*TINY, f"corpus={corpus}", "save_interval=1", "keep_checkpoints=2"]
    run(config("train", *base, f"run_dir={r1}", "max_iterations=3"), "train")
    assert sorted(p.name for p in r1.glob("model_*.pt")) == ["model_1.pt", "model_2.pt"]
    assert list((r1 / "git").glob("*.diff"))  # rsl-rl's code-state logging is on by default
    (r1 / "model_best.pt").write_bytes((r1 / "model_1.pt").read_bytes())
    stale = r1 / f".model_7.pt.{_dead_pid()}.tmp"
    stale.write_bytes(b"partial")

    last = run(config("train", *base, f"resume={r1 / 'model_2.pt'}", "max_iterations=3"), "train")
    names = sorted(p.name for p in r1.glob("model_*.pt"))
    assert names == ["model_1.pt", "model_2.pt", "model_4.pt", "model_5.pt", "model_best.pt"], (
        names
    )  # resumed-from, older + best kept
    assert Path(last) == r1 / "model_5.pt" and Path(last).is_file()
    assert not stale.exists() and not (r1 / ".lock").exists()
    history = yaml.safe_load((r1 / "config_history.yaml").read_text())
    assert [h["start_iteration"] for h in history] == [0, 3]
    assert history[0]["resumed_from"] is None and history[1]["resumed_from"] == str(r1 / "model_2.pt")
    assert yaml.safe_load((r1 / "config.yaml").read_text())["resume"] == str(r1 / "model_2.pt")

    run(config("train", *base, f"resume={last}", f"run_dir={r2}", "max_iterations=1", "log_git_diff=false"), "train")
    assert (r2 / "model_6.pt").is_file() and not (r1 / "model_6.pt").exists()
    assert load_checkpoint(r2 / "model_6.pt", CHECKPOINT_KIND)["iteration"] == 6
    assert not list(r2.rglob("*.diff"))  # git logging off: no diff of the working tree in the run dir


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_saves_a_checkpoint_and_exits_nonzero(tmp_path, corpus, sig, code):
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(REPO_ROOT / "scripts" / "train.py"),
        *TINY,
        f"corpus={corpus}",
        f"run_dir={run_dir}",
        "max_iterations=100000",
        "save_interval=100000",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # the child starts with SIGINT ignored, as under a background `&` start (issue 28): the stage's own handler
    # must still turn the signal into a saved checkpoint
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=REPO_ROOT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    seen = []
    for line in proc.stdout:  # wait until training runs (an iteration was logged)
        seen.append(line)
        if "Learning iteration" in line:
            break
    proc.send_signal(sig)
    try:
        rest, _ = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"the stage ignored {signal.Signals(sig).name} and kept training")
    assert proc.returncode == code, "".join(seen[-20:]) + rest[-3000:]
    m = re.search(r"interrupted after iteration (\d+); saved (\S+)", rest)
    assert m, rest[-3000:]
    assert load_checkpoint(m.group(2), CHECKPOINT_KIND)["iteration"] == int(m.group(1))
    assert not (run_dir / ".lock").exists()


# ------------------------------------------------------------------------------------------- interrupts (issue 22)
def _interrupt_after_step(monkeypatch, n: int, on_interrupt=lambda: None) -> None:
    """Raise KeyboardInterrupt right after the ``n``-th AdamW step (1-based): weights and Adam state half updated."""
    real, count = torch.optim.AdamW.step, [0]

    def step(self, *args, **kwargs):
        out = real(self, *args, **kwargs)
        count[0] += 1
        if count[0] == n:
            on_interrupt()
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(torch.optim.AdamW, "step", step)


STEPS_PER_UPDATE = 5  # TINY: 2 envs x 4 steps = 1 mini-batch, ppo.num_learning_epochs = 5


def _states_equal(a: dict, b: dict) -> bool:
    keys = ("actor_state_dict", "critic_state_dict")
    same = all(torch.equal(a[k][n], b[k][n]) for k in keys for n in a[k]) and a[keys[0]].keys() == b[keys[0]].keys()
    adam = lambda c: [t for s in c["optimizer_state_dict"]["state"].values() for t in s.values()]  # noqa: E731
    return (
        same and all(torch.equal(x, y) for x, y in zip(adam(a), adam(b))) and a["learning_rate"] == b["learning_rate"]
    )


def test_interrupt_mid_update_saves_the_last_finished_iteration(tmp_path, corpus, monkeypatch, capsys):
    base = [*TINY, f"corpus={corpus}", "log_git_diff=false"]
    ref_dir, run_dir = tmp_path / "ref", tmp_path / "run"
    run(config("train", *base, f"run_dir={ref_dir}", "max_iterations=2"), "train")  # clean iterations 0, 1
    reference = load_checkpoint(ref_dir / "model_1.pt", CHECKPOINT_KIND)
    _interrupt_after_step(monkeypatch, 2 * STEPS_PER_UPDATE + 3)  # inside iteration 2's update
    with pytest.raises(TrainingInterrupted) as e:
        run(config("train", *base, f"run_dir={run_dir}", "max_iterations=10", "save_interval=100"), "train")
    assert e.value.checkpoint == run_dir / "model_1.pt"
    assert sorted(p.name for p in run_dir.glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]  # 0: rsl-rl's it%N==0
    saved = load_checkpoint(run_dir / "model_1.pt", CHECKPOINT_KIND)
    assert saved["iteration"] == 1 and _states_equal(saved, reference)  # the state after iteration 1, not 2's half
    assert saved["elapsed_steps"] == reference["elapsed_steps"] == 2 * 2 * 4
    assert "interrupted after iteration 1; saved" in capsys.readouterr().out


def test_interrupt_never_replaces_a_clean_checkpoint(tmp_path, corpus, monkeypatch, capsys):
    run_dir, clean = tmp_path / "run", {}
    _interrupt_after_step(
        monkeypatch, 2 * STEPS_PER_UPDATE + 3, lambda: clean.update(bytes=(run_dir / "model_1.pt").read_bytes())
    )
    with pytest.raises(TrainingInterrupted) as e:
        run(
            config(
                "train",
                *TINY,
                f"corpus={corpus}",
                f"run_dir={run_dir}",
                "max_iterations=10",
                "save_interval=1",
                "keep_checkpoints=0",
                "log_git_diff=false",
            ),
            "train",
        )
    assert e.value.checkpoint == run_dir / "model_1.pt"
    assert (run_dir / "model_1.pt").read_bytes() == clean["bytes"]  # untouched
    assert sorted(p.name for p in run_dir.glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    assert "already on disk; nothing new written" in capsys.readouterr().out


def test_interrupt_before_the_first_iteration_finished_saves_nothing(tmp_path, corpus, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    _interrupt_after_step(monkeypatch, 2)  # inside iteration 0's update
    with pytest.raises(TrainingInterrupted, match="no checkpoint written") as e:
        run(
            config("train", *TINY, f"corpus={corpus}", f"run_dir={run_dir}", "max_iterations=10", "log_git_diff=false"),
            "train",
        )
    assert e.value.checkpoint is None and e.value.exit_code == 130
    assert not list(run_dir.glob("*.pt"))  # no model_0.pt "after iteration 0", no policy.pt
    assert "interrupted before iteration 0 finished; nothing saved" in capsys.readouterr().out


def test_iteration_snapshot_is_a_copy_and_tracks_what_is_on_disk():
    w = torch.zeros(3)
    snap = IterationSnapshot()
    assert snap.iteration is None and snap.unsaved() is None
    snap.record(4, {"net": {"w": w}, "lr": 1e-3, "groups": [{"m": w}]})
    w += 1.0  # the live tensor moves on (the next update)
    it, state = snap.unsaved()
    assert (
        it == 4
        and torch.equal(state["net"]["w"], torch.zeros(3))
        and torch.equal(state["groups"][0]["m"], torch.zeros(3))
    )
    snap.mark_saved(4, "model_4.pt")
    assert snap.unsaved() is None and snap.saved_path == Path("model_4.pt")
    snap.record(5, {"net": {"w": w}})
    assert snap.unsaved()[0] == 5


# ------------------------------------------------------------------------------------------- config (issue 22)
@pytest.mark.parametrize(
    "override,message",
    [
        ("env.sim_backend=physx", "field 'env.sim_backend': expected one of ['auto', 'warp', 'mujoco'], got 'physx'"),
        ("ppo.activation=relu6", "field 'ppo.activation': expected one of ['elu', 'selu'"),
        ("env.episode_length_s=-10", "field 'env.episode_length_s': expected a finite number > 0, got -10"),
        ("num_envs=-1", "field 'num_envs': expected an integer >= 0"),
    ],
)
def test_meaningless_train_values_are_one_line(tmp_path, override, message):
    with pytest.raises(ConfigError) as e:
        run(config("train", *TINY, f"corpus={tmp_path}", f"run_dir={tmp_path / 'run'}", override), "train")
    assert message in str(e.value) and "\n" not in str(e.value) and not (tmp_path / "run").exists()


def test_eval_horizon_below_a_second_is_refused(tmp_path):
    # a do-nothing policy survives the first 0.78 s of the synthetic walking clips (docs/reliability.md)
    with pytest.raises(ConfigError, match=r"field 'horizon_s': expected a finite number >= 1.0, got 0.5"):
        run(config("eval", "stage=1", "expert=trashcan", f"checkpoint={tmp_path / 'm.pt'}", "horizon_s=0.5"), "eval")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_device_cuda_without_cuda_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match="field 'device': device 'cuda' requested but torch sees no CUDA device"):
        run(config("train", *TINY[:-1], "device=cuda", f"corpus={tmp_path}", f"run_dir={tmp_path / 'r'}"), "train")


def test_num_envs_beyond_memory_is_refused_up_front(tmp_path):
    from chip.stages.run_control import MIB_PER_ENV, check_memory

    gib = 2**30
    check_memory(1000, 24, "cpu", available=gib)  # 1000 x 0.8 MiB = 0.78 GiB fits in 1 GiB
    with pytest.raises(
        ConfigError,
        match=r"field 'num_envs': 2000 envs need about 1.6 GiB on cpu .* 1.0 GiB are "
        r"free; use num_envs <= 1280",
    ):  # 1 GiB / 0.8 MiB = 1280
        check_memory(2000, 24, "cpu", available=gib)
    with pytest.raises(ConfigError, match="use num_envs <= 640"):  # twice the rollout: twice the memory
        check_memory(1000, 48, "cpu", available=gib)
    assert MIB_PER_ENV == 0.8
    with pytest.raises(ConfigError, match="field 'num_envs': 100000000 envs need about 78125.0 GiB"):
        run(config("train", *TINY, "num_envs=100000000", f"corpus={tmp_path}", f"run_dir={tmp_path / 'r'}"), "train")
    assert not (tmp_path / "r").exists()


def _stage2(*overrides: str):
    from omegaconf import OmegaConf

    from chip.stages.config import Stage2Config

    # num_envs=0 (the default, auto) is resolved by announce_setup before validation
    return OmegaConf.merge(OmegaConf.structured(Stage2Config), OmegaConf.from_dotlist(["num_envs=64", *overrides]))


@pytest.mark.parametrize(
    "override,message",
    [
        ("student.code_dim=0", "field 'student.code_dim': expected an integer >= 1, got 0"),
        ("prior.n_heads=3", "field 'prior.n_heads': 3 attention heads do not divide prior.d_model=512"),
        ("heldout_fraction=0", "field 'heldout_fraction': expected a finite number in (0, 1), got 0"),
        ("heldout_fraction=1.5", "field 'heldout_fraction': expected a finite number in (0, 1), got 1.5"),
        ("env.episode_length_s=-1", "field 'env.episode_length_s': expected a finite number > 0"),
        ("env.sim_backend=bullet", "field 'env.sim_backend': expected one of"),
    ],
)
def test_meaningless_stage2_values_are_one_line(override, message):
    from chip.stages.config import validate_stage2_config

    validate_stage2_config(_stage2())  # the defaults pass
    with pytest.raises(ConfigError) as e:
        validate_stage2_config(_stage2(override))
    assert message in str(e.value) and "\n" not in str(e.value)


def test_bare_argument_says_to_quote_a_path_with_spaces():
    from chip.utils.config import bare_argument_error

    assert bare_argument_error(["stage=1", "corpus=/data/my", "clips"]) == (
        "argument 'clips' is not key=value; if it belongs to 'corpus=/data/my' (a path with spaces), quote it: "
        "corpus='/data/my clips'"
    )
    assert bare_argument_error(["stage=1", "--cfg", "job", "-m", "seed=1,2"]) is None
    assert "is not key=value" in bare_argument_error(["trashcan"])
