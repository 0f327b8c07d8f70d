"""Issue 22, "one clear line for every user error": each careless command below ends in exactly one stderr line
``error: …`` (exit 1) naming the field, the value and what was expected — never a traceback, never Hydra's
multi-line report, and before any training or rollout starts.

The scripts run in this process as ``python scripts/<script> ARGS`` would run them (``runpy`` with ``sys.argv``:
the modules are imported once, so a case costs well under a second); ``test_a_subprocess_*`` checks the same
path in a real subprocess once. ``python tests/test_user_errors.py`` prints the table of every case (one line /
traceback / multi-line / exit 0).
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import re
import runpy
import shutil
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from fs_probe import unwritable_dir

from chip import REPO_ROOT

COMMITTED = REPO_ROOT / "checkpoints" / "trashcan" / "policy.pt"
TINY1 = [
    "stage=1",
    "expert=trashcan",
    "num_envs=2",
    "device=cpu",
    "ppo.num_steps_per_env=4",
    "ppo.hidden_dims=[16]",
    "log_git_diff=false",
    "max_iterations=1",
]
TINY2 = [
    "stage=2",
    "experts=checkpoints",
    "num_envs=2",
    "device=cpu",
    "max_iterations=1",
    "distill.num_steps_per_env=2",
    "distill.minibatch_size=4",
    "student.encoder_hidden=[16]",
    "student.decoder_hidden=[16]",
    "student.n_codes=8",
    "prior.d_model=16",
    "prior.n_heads=2",
    "prior.d_ff=16",
    "prior.n_layers=1",
    "prior.tokenizer_hidden=16",
]
TINY3 = ["stage=3", "num_envs=2", "device=cpu", "max_iterations=1", "post_training.num_steps_per_env=2"]


def run_here(script: str, *argv: str, timeout_s: int = 120, full_error: bool = False) -> tuple[int, str, str]:
    """``python scripts/<script> ARGV`` in this process: (exit code, stdout, stderr). A command still running after
    ``timeout_s`` (e.g. blocked on a FIFO) is interrupted and reported as exit code -1. ``full_error``: with
    ``HYDRA_FULL_ERROR=1`` (else without it)."""

    def blocked(signum, frame):
        raise TimeoutError(f"blocked for {timeout_s} s")

    out, err = io.StringIO(), io.StringIO()
    old_argv, old_alarm = sys.argv, signal.signal(signal.SIGALRM, blocked)
    env = os.environ.pop("HYDRA_FULL_ERROR", None)
    if full_error:
        os.environ["HYDRA_FULL_ERROR"] = "1"
    sys.argv = [str(REPO_ROOT / "scripts" / script), *argv]
    signal.alarm(timeout_s)
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(sys.argv[0], run_name="__main__")
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        if not isinstance(e.code, (int, type(None))):
            err.write(f"{e.code}\n")
    except TimeoutError:
        code = -1
    except BaseException:  # noqa: BLE001 - an uncaught exception is what a user would see as a traceback
        import traceback

        err.write(traceback.format_exc())
        code = 1
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old_alarm)
        sys.argv = old_argv
        os.environ.pop("HYDRA_FULL_ERROR", None)
        if env is not None:
            os.environ["HYDRA_FULL_ERROR"] = env
    return code, out.getvalue(), err.getvalue()


PROGRESS = re.compile(r"^[\w ]+: +\d+%\|.*\]$")  # a tqdm bar (loading clips, forward kinematics)


def classify(code: int, stderr: str) -> str:
    """'one line' when, progress bars aside, stderr shows exactly one line and it starts with ``error: ``. Each
    line is taken as a terminal shows it (its last carriage-return segment)."""
    shown = [line.split("\r")[-1] for line in stderr.split("\n")]
    lines = [line for line in shown if line.strip() and not PROGRESS.match(line.strip())]
    if code == -1:
        return "blocked"
    if code == 0:
        return "exit 0"
    if "Traceback" in stderr:
        return "traceback"
    if len(lines) == 1 and lines[0].startswith("error: "):
        return "one line"
    if len(lines) == 1 and "error: " in lines[0]:
        return "error mid-line"
    return f"multi-line ({len(lines)})"


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    return make_files(tmp_path_factory.mktemp("user_errors"))


def make_files(root: Path) -> dict[str, Path]:
    """The inputs the cases point at: a tiny corpus, one with a FIFO, one with a clip of an unknown object asset,
    a plain file, an unwritable directory, a copy of the committed Stage-I policy, a tiny Stage-II checkpoint."""
    from chip.motion.synthetic import write_synthetic_corpus

    f = {"root": root, "corpus": write_synthetic_corpus(root / "corpus", ("trashcan",), 1, 1.0)}
    f["corpus2"] = write_synthetic_corpus(root / "corpus2", ("locomotion", "trashcan"), 1, 1.0)
    fifo = write_synthetic_corpus(root / "fifo", ("trashcan",), 1, 1.0)
    os.mkfifo(fifo / "trashcan" / "pipe.npz")
    f["fifo"] = fifo
    asset = write_synthetic_corpus(root / "asset", ("trashcan",), 1, 1.0)
    clip = next((asset / "trashcan").glob("*.npz"))
    arrays = dict(np.load(clip))
    arrays["object_assets"] = np.array(["garbagecan"], dtype="U64")  # not a registered asset id
    np.savez_compressed(clip, **arrays)
    f["asset"], f["asset_clip"] = asset, clip
    (root / "file").write_text("not a directory\n")
    f["file"], f["ro"] = root / "file", unwritable_dir()
    f["policy"] = root / "ckpt" / "policy.pt"
    f["policy"].parent.mkdir()
    shutil.copy(COMMITTED, f["policy"])
    sys.path.insert(0, str(Path(__file__).parent))
    from test_stage3_cli import tiny_stage2_checkpoint

    f["stage2"] = tiny_stage2_checkpoint(root / "stage2")
    return f


# (id, script, arguments (str.format'ed with the files), what the one line must contain)
CASES = [
    # ---- stage / config choices (Hydra)
    ("train stage=4", "train.py", ["stage=4"], ["field 'stage': expected one of [1, 2, 3], got 4"]),
    ("eval stage=4", "eval.py", ["stage=4"], ["field 'stage': expected one of [1, 2, 3], got 4"]),
    ("train stage=abc", "train.py", ["stage=abc"], ["field 'stage': expected one of [1, 2, 3], got 'abc'"]),
    (
        "train expert unknown",
        "train.py",
        ["stage=1", "expert=trashbin"],
        [
            "field 'expert': expected one of ['hsi', 'largetable', 'locomotion', 'plasticbox', 'trashcan', "
            "'woodchair'] (configs/expert/*.yaml), got 'trashbin'"
        ],
    ),
    ("eval expert unknown", "eval.py", ["stage=1", "expert=trashbin"], ["field 'expert'", "got 'trashbin'"]),
    (
        "train task unknown",
        "train.py",
        ["stage=3", "task=navigate"],
        [
            "field 'task': expected one of ['compositional', 'navigation', 'relocation'] (configs/task/*.yaml), "
            "got 'navigate'"
        ],
    ),
    (
        "eval task unknown (no stage)",
        "eval.py",
        ["task=navigate"],
        ["field 'task': expected one of ['compositional', 'navigation', 'relocation']", "got 'navigate'"],
    ),
    ("eval stage=3 task unknown", "eval.py", ["stage=3", "task=navigate"], ["field 'task'", "got 'navigate'"]),
    (
        "eval stage=1 task=",
        "eval.py",
        ["stage=1", "task=compositional"],
        ["'task' is not a field of the stage-1 eval config (EvalConfig) (a Stage-III field: pass stage=3)"],
    ),
    (
        "train unknown field",
        "train.py",
        [*TINY1, "num_env=4"],
        ["'num_env' is not a field of the stage-1 train config (TrainConfig); check its spelling"],
    ),
    (
        "train unknown nested field",
        "train.py",
        [*TINY1, "ppo.learning_rat=1e-3"],
        ["'ppo.learning_rat' is not a field of the stage-1 train config"],
    ),
    (
        "train stage=3 Stage I's ppo group",
        "train.py",
        [*TINY3, "prior_checkpoint={stage2}", "ppo.kl_coef=0"],
        ["'ppo' is not a field of the stage-3 train config (Stage3Config); check its spelling"],
    ),
    (
        "train field of wrong type",
        "train.py",
        [*TINY1, "max_iterations=lots"],
        ["field 'max_iterations': Value 'lots' of type 'str' could not be converted to Integer"],
    ),
    (
        "train stage=2 field of stage 1",
        "train.py",
        ["stage=2", "expert=trashcan"],
        ["'expert' is not a field of the stage-2 train config (Stage2Config)"],
    ),
    (
        "train malformed override",
        "train.py",
        [*TINY1, "ppo.hidden_dims=[16"],
        ["argument 'ppo.hidden_dims=[16' is not a valid override"],
    ),
    (
        "train +key adds an unknown key",
        "train.py",
        [*TINY1, "+foo=1", "corpus={corpus}"],
        ["'+foo=1': '+' adds a new key to the stage-1 train config (TrainConfig), which the stage never reads"],
    ),
    (
        "eval stage=3 +key adds an unknown key",
        "eval.py",
        ["stage=3", "task=navigation", "prior_checkpoint={stage2}", "+post_training.kl=0", "device=cpu"],
        ["'+post_training.kl=0': '+' adds"],
    ),
    (
        "train ++key on no field",
        "train.py",
        [*TINY1, "++ppo.learning_rat=1e-3", "corpus={corpus}"],
        ["'ppo.learning_rat' is not a field of the stage-1 train config (TrainConfig) ('++' adds it)"],
    ),
    # ---- values that cannot mean anything
    (
        "train device=cuda without CUDA",
        "train.py",
        [*TINY1, "device=cuda", "corpus={corpus}", "run_dir={root}/r1"],
        ["field 'device'", "'cuda'", "no CUDA"],
    ),
    (
        "eval device=cuda without CUDA",
        "eval.py",
        ["stage=1", "checkpoint={policy}", "device=cuda", "output={root}/e1.json", "corpus={corpus}"],
        ["'cuda'", "no CUDA"],
    ),
    (
        "train stage=2 device=cuda",
        "train.py",
        [*TINY2, "device=cuda", "corpus={corpus2}", "run_dir={root}/r2"],
        ["'cuda'", "no CUDA"],
    ),
    (
        "train stage=3 device=cuda",
        "train.py",
        [*TINY3, "device=cuda", "prior_checkpoint={stage2}", "run_dir={root}/r3"],
        ["'cuda'", "no CUDA"],
    ),
    (
        "train backend unknown",
        "train.py",
        [*TINY1, "env.sim_backend=physx", "corpus={corpus}"],
        ["field 'env.sim_backend'", "'physx'", "expected one of"],
    ),
    (
        "train stage=2 backend unknown",
        "train.py",
        [*TINY2, "env.sim_backend=bullet", "corpus={corpus2}"],
        ["field 'env.sim_backend'", "'bullet'", "expected one of"],
    ),
    (
        "train activation unknown",
        "train.py",
        [*TINY1, "ppo.activation=relu6", "corpus={corpus}"],
        ["field 'ppo.activation'", "'relu6'", "expected one of"],
    ),
    (
        "train stage=2 heldout_fraction=1.5",
        "train.py",
        [*TINY2, "heldout_fraction=1.5", "corpus={corpus2}"],
        ["field 'heldout_fraction'", "1.5", "(0, 1)"],
    ),
    (
        "train stage=2 heldout_fraction=0",
        "train.py",
        [*TINY2, "heldout_fraction=0", "corpus={corpus2}"],
        ["field 'heldout_fraction'", "(0, 1)"],
    ),
    (
        "train stage=2 heads do not divide",
        "train.py",
        [*TINY2, "prior.n_heads=3", "corpus={corpus2}"],
        ["field 'prior.n_heads'", "3", "prior.d_model=16"],
    ),
    (
        "train stage=2 code_dim=0",
        "train.py",
        [*TINY2, "student.code_dim=0", "corpus={corpus2}"],
        ["field 'student.code_dim'", "0"],
    ),
    ("train split=real_heldout", "train.py", [*TINY1, "split=real_heldout", "corpus={corpus}"], ["field 'split'"]),
    (
        "eval split unknown",
        "eval.py",
        ["stage=1", "checkpoint={policy}", "split=test", "device=cpu"],
        ["field 'split'", "'test'", "real_heldout"],
    ),
    (
        "eval stage=3 split unknown",
        "eval.py",
        [
            "stage=3",
            "task=navigation",
            "prior_checkpoint={stage2}",
            "split=test",
            "device=cpu",
            "output={root}/e3.json",
        ],
        ["stage-3 eval config: field 'split': expected one of ['heldout', 'train'], got 'test'"],
    ),
    (
        "eval stage=3 room unknown",
        "eval.py",
        [
            "stage=3",
            "task=navigation",
            "prior_checkpoint={stage2}",
            "scenes=[room_999]",
            "device=cpu",
            "output={root}/e3.json",
        ],
        ["field 'scenes': ['room_999'] are not rooms of split 'train'; expected ids among room_000..room_039"],
    ),
    (
        "train stage=3 room split unknown",
        "train.py",
        [*TINY3, "prior_checkpoint={stage2}", "env.split=test"],
        ["stage-3 train config: field 'env.split'", "got 'test'"],
    ),
    (
        "train stage=3 room not in split",
        "train.py",
        [*TINY3, "prior_checkpoint={stage2}", "env.split=heldout", "env.scenes=[room_000]"],
        ["field 'env.scenes': ['room_000'] are not rooms of split 'heldout'"],
    ),
    (
        "train num_envs beyond memory",
        "train.py",
        [*TINY1, "num_envs=100000000", "corpus={corpus}"],
        ["field 'num_envs'", "100000000", "GiB", "use num_envs <="],
    ),
    (
        "train stage=2 num_envs beyond memory",
        "train.py",
        [*TINY2, "num_envs=100000000", "corpus={corpus2}"],
        ["field 'num_envs'", "100000000", "use num_envs <="],
    ),
    (
        "train stage=3 num_envs beyond memory",
        "train.py",
        [*TINY3, "num_envs=100000000", "prior_checkpoint={stage2}"],
        ["field 'num_envs'", "100000000", "use num_envs <="],
    ),
    # ---- files and directories
    (
        "train run_dir is a file",
        "train.py",
        [*TINY1, "corpus={corpus}", "run_dir={file}"],
        ["run_dir", "is a file, not a directory"],
    ),
    (
        "train run_dir read-only",
        "train.py",
        [*TINY1, "corpus={corpus}", "run_dir={ro}/run"],
        ["run_dir", "is not writable"],
    ),
    (
        "train stage=2 run_dir read-only",
        "train.py",
        [*TINY2, "corpus={corpus2}", "run_dir={ro}/run"],
        ["run_dir", "is not writable"],
    ),
    (
        "train stage=3 run_dir is a file",
        "train.py",
        [*TINY3, "prior_checkpoint={stage2}", "run_dir={file}"],
        ["run_dir", "is a file"],
    ),
    (
        "eval output read-only",
        "eval.py",
        ["stage=1", "checkpoint={policy}", "device=cpu", "output={ro}/e.json", "corpus={root}/no_corpus"],
        ["eval output directory", "is not writable"],
    ),
    (
        "eval stage=2 output read-only",
        "eval.py",
        ["stage=2", "checkpoint={root}/none.pt", "device=cpu", "output={ro}/e.json"],
        ["is not writable"],
    ),
    (
        "eval stage=3 output read-only",
        "eval.py",
        ["stage=3", "task=navigation", "prior_checkpoint={stage2}", "device=cpu", "output={ro}/e.json"],
        ["is not writable"],
    ),
    ("eval checkpoint missing", "eval.py", ["stage=1", "checkpoint={root}/none.pt", "device=cpu"], ["none.pt"]),
    ("train corpus missing", "train.py", [*TINY1, "corpus={root}/no_corpus", "run_dir={root}/r4"], ["no_corpus"]),
    ("train resume missing", "train.py", [*TINY1, "corpus={corpus}", "resume={root}/none.pt"], ["none.pt"]),
    (
        "train unknown object asset in a clip",
        "train.py",
        [*TINY1, "corpus={asset}", "run_dir={root}/r5"],
        ["{asset_clip}", "object_assets", "garbagecan"],
    ),
    (
        "train FIFO in the corpus",
        "train.py",
        [*TINY1, "corpus={fifo}", "run_dir={root}/r6"],
        ["pipe.npz", "not a regular file"],
    ),
    (
        "train unquoted path with spaces",
        "train.py",
        ["stage=1", "corpus={root}/my", "clips"],
        ["'clips' is not key=value", "corpus='{root}/my clips'"],
    ),
    (
        "eval unquoted path with spaces",
        "eval.py",
        ["stage=1", "checkpoint={root}/my", "policy.pt"],
        ["quote it: checkpoint='{root}/my policy.pt'"],
    ),
    # ---- make_data
    ("make_data --out read-only", "make_data.py", ["--out", "{ro}/corpus"], ["is not writable"]),
    ("make_data --out is a file", "make_data.py", ["--out", "{file}"], ["--out {file} is a file"]),
    ("make_data --scale 0", "make_data.py", ["--scale", "0"], ["error: --scale must be a finite number > 0, got 0.0"]),
    ("make_data --scale nan", "make_data.py", ["--scale", "nan"], ["--scale must be a finite number > 0, got nan"]),
    ("make_data --scale inf", "make_data.py", ["--scale", "inf"], ["--scale must be a finite number > 0, got inf"]),
    ("make_data --scale abc", "make_data.py", ["--scale", "abc"], ["argument --scale: invalid float value: 'abc'"]),
    (
        "make_data --workers 0",
        "make_data.py",
        ["--workers", "0", "--out", "{root}/c0"],
        ["--workers must be >= 1, got 0"],
    ),
    ("make_data --seed -1", "make_data.py", ["--seed", "-1", "--out", "{root}/c0"], ["--seed must be >= 0, got -1"]),
    ("make_data unknown flag", "make_data.py", ["--outdir", "x"], ["unrecognized arguments: --outdir x"]),
    (
        "make_data unquoted path with spaces",
        "make_data.py",
        ["--out", "{root}/my", "corpus"],
        ["quote it: --out '{root}/my corpus'"],
    ),
    # ---- the documented forms still pick their stage
    (
        "eval task=compositional is stage 3",
        "eval.py",
        ["task=compositional", "device=cpu"],
        ["eval.py stage=3 task=compositional needs checkpoint=PATH"],
    ),
    (
        "eval stage=1 expert=trashcan is stage 1",
        "eval.py",
        ["stage=1", "expert=trashcan", "checkpoint={root}/none.pt", "device=cpu"],
        ["checkpoint {root}/none.pt does not exist"],
    ),
]


def _format(args: list[str], files: dict[str, Path]) -> list[str]:
    return [a.format(**files) for a in args]


# cases whose fix lies outside the entry points (docs/reliability.md, "Not covered here")
XFAIL: dict[str, str] = {}  # none left (the library's progress bars close on a refusal since the fix in _load)


@pytest.fixture(autouse=True)
def no_corpus_build(monkeypatch):
    """A make_data case that got past its checks fails here instead of building a corpus (minutes of CPU)."""
    import chip.motion.procedural.corpus as corpus

    def refuse(*a, **k):
        raise RuntimeError("test_user_errors: make_data started a corpus build")

    monkeypatch.setattr(corpus, "make_jobs", refuse)


@pytest.mark.parametrize(
    "case",
    [pytest.param(c, marks=pytest.mark.xfail(reason=XFAIL[c[0]], strict=True)) if c[0] in XFAIL else c for c in CASES],
    ids=[c[0] for c in CASES],
)
def test_user_error_is_one_line(case, files):
    name, script, args, expected = case
    if "device=cuda" in args and torch.cuda.is_available():
        pytest.skip("needs a machine without CUDA")
    code, _, stderr = run_here(script, *_format(args, files))
    assert classify(code, stderr) == "one line", stderr[-3000:]
    assert code == 1, code
    for text in _format(expected, files):
        assert text in stderr, (text, stderr)


def test_full_disk_is_one_line(files, monkeypatch):
    """ENOSPC at the run's first file write (``config.yaml``): one line naming the file, exit 1."""

    def full(_fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    code, _, stderr = run_here("train.py", *TINY1, f"corpus={files['corpus']}", f"run_dir={files['root'] / 'full'}")
    monkeypatch.undo()
    assert classify(code, stderr) == "one line", stderr[-3000:]
    assert "no space left on device" in stderr and str(files["root"] / "full") in stderr


def test_the_stage_is_read_with_hydras_override_parser():
    from chip.stages.cli import choose_stage, parse_overrides
    from chip.utils.config import ConfigError

    assert choose_stage(parse_overrides(["stage=2", "seed=1"])) == 2
    assert choose_stage(parse_overrides(["stage='3'"])) == 3  # a quoted stage is the same stage
    assert choose_stage(parse_overrides(["-m", "stage=2", "--cfg", "job"])) == 2  # flags and their values skipped
    assert choose_stage(parse_overrides(["task=relocation"])) == 3  # task= alone: Stage III
    assert choose_stage(parse_overrides(["stage=1", "task=relocation"])) == 1  # an explicit stage wins
    assert choose_stage(parse_overrides(["expert=trashcan"])) == 1
    for bad in ("stage=true", "stage=2.0", "stage=[1,2]", "stage=0"):
        with pytest.raises(ConfigError, match="field 'stage': expected one of \\[1, 2, 3\\]"):
            choose_stage(parse_overrides([bad]))


def test_only_keys_outside_the_config_are_refused():
    """``++`` on an existing field and Hydra's own ``+hydra.*`` pass; the composed config is the reference."""
    from chip.stages.cli import STAGE_CONFIGS, added_key_error, compose, parse_overrides, unknown_forced_key
    from chip.stages.config import register_configs

    register_configs()
    cfg = compose(STAGE_CONFIGS["train"][1], ["stage=1"])
    assert unknown_forced_key(cfg, parse_overrides(["++seed=2", "++ppo.learning_rate=1e-3", "seed=3"])) is None
    assert unknown_forced_key(cfg, parse_overrides(["++seed=2", "++ppo.learning_rat=1"])) == "ppo.learning_rat"
    assert added_key_error(parse_overrides(["seed=2", "++seed=3", "+hydra.job.name=x"]), "train", 1) is None
    assert "'+seed=2'" in added_key_error(parse_overrides(["seed=1", "+seed=2"]), "train", 1)


def test_the_stage_itself_refuses_rooms_outside_the_split():
    """``validate_stage3_*config`` (what ``stage3.train`` / ``evaluate`` run) check the rooms, not only the CLI."""
    from chip.stages.cli import compose
    from chip.stages.stage3_config import (
        register_stage3_configs,
        validate_stage3_config,
        validate_stage3_eval_config,
    )
    from chip.utils.config import ConfigError

    register_stage3_configs()
    cfg = compose("eval_stage3", ["stage=3", "task=navigation", "prior_checkpoint=x.pt", "split=test"])
    with pytest.raises(ConfigError, match="field 'split': expected one of \\['heldout', 'train'\\], got 'test'"):
        validate_stage3_eval_config(cfg)
    cfg = compose("train_stage3", ["stage=3", "num_envs=2", "prior_checkpoint=x.pt", "env.scenes=[room_999]"])
    with pytest.raises(ConfigError, match="field 'env.scenes': \\['room_999'\\] are not rooms of split 'train'"):
        validate_stage3_config(cfg)


def test_hydra_full_error_shows_the_traceback(files):
    code, _, stderr = run_here(
        "eval.py",
        "stage=3",
        "task=navigation",
        f"prior_checkpoint={files['stage2']}",
        "split=test",
        "device=cpu",
        full_error=True,
    )
    assert code == 1 and "Traceback" in stderr and "ConfigError: stage-3 eval config: field 'split'" in stderr
    code, _, stderr = run_here("train.py", "stage=1", "expert=trashbin", full_error=True)
    assert code == 1 and "Could not find 'expert/trashbin'" in stderr  # Hydra's own full report


def test_a_subprocess_gets_the_same_one_line():
    """The real command, not the in-process run: Hydra's report of an unknown task is one line."""
    from cli import run_script

    out = run_script("eval.py", "task=navigate", full_error=False)
    assert out.returncode == 1 and out.stderr == (
        "error: field 'task': expected one of ['compositional', 'navigation', 'relocation'] (configs/task/*.yaml), "
        "got 'navigate'\n"
    )


def print_table() -> None:  # pragma: no cover - the probe: python tests/test_user_errors.py
    import tempfile

    import chip.motion.procedural.corpus as corpus

    corpus.make_jobs = lambda *a, **k: (_ for _ in ()).throw(RuntimeError("a corpus build started"))
    f = make_files(Path(tempfile.mkdtemp(prefix="user_errors")))
    for name, script, args, expected in CASES:
        code, _, stderr = run_here(script, *_format(args, f))
        kind = classify(code, stderr)
        missing = [t for t in _format(expected, f) if t not in stderr]
        lines = [line for line in stderr.splitlines() if line.strip()]
        print(
            f"{name:42s} | {kind:15s} | {'ok' if not missing and kind == 'one line' else 'MISSING ' + str(missing)}"
            f" | {(lines[-1] if lines else '')[:160]}",
            flush=True,
        )


if __name__ == "__main__":
    print_table()
