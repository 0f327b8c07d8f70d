"""Issue 29 §5, the remaining one-line errors: each command below ends in one stderr line ``error: …`` (or, for
SIGINT, one line and exit 130), never a traceback, before any rollout. The commands run as ``python scripts/<script>``
would (``test_user_errors.run_here``, in this process); SIGINT goes to a real child process. docs/reliability.md
(§5) lists each promise with the mutation its test catches."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from test_user_errors import TINY1, TINY3, classify, run_here

from chip import REPO_ROOT

COMMITTED = REPO_ROOT / "checkpoints" / "trashcan" / "policy.pt"


def one_line(script: str, *argv: str) -> str:
    code, _, stderr = run_here(script, *argv)
    assert classify(code, stderr) == "one line" and code == 1, stderr[-3000:]
    return stderr


def test_the_quoting_hint_only_where_the_value_has_spaces_or_brackets(tmp_path):
    err = one_line("eval.py", "stage=1", f"checkpoint={tmp_path}/ö/policy.pt", "device=cpu")
    assert "spaces or brackets" not in err  # shell quoting does not help: Hydra's lexer refuses 'ö' unquoted
    assert f"Hydra reads 'ö' only inside quotes: pass checkpoint=\"'{tmp_path}/ö/policy.pt'\"" in err
    err = one_line("eval.py", "stage=1", f"checkpoint='{tmp_path}/ö/policy.pt'", "device=cpu")  # the form given
    assert "does not exist" in err
    err = one_line("train.py", *TINY1, "ppo.hidden_dims=[16")
    assert "quote a value with spaces or brackets, e.g. ppo.hidden_dims='[256,256]'" in err


@pytest.mark.parametrize("seed", ["18446744073709551617", "-1"])
def test_a_seed_beyond_64_bits_or_negative_is_one_line(seed, tmp_path):
    err = one_line("train.py", *TINY1, f"seed={seed}", f"run_dir={tmp_path}/run")
    assert f"field 'seed': expected an integer in [0, 2**63 - 1], got {seed}" in err
    assert not (tmp_path / "run").exists()
    err = one_line("eval.py", "stage=3", "task=navigation", "prior_checkpoint=x.pt", f"seed={seed}", "device=cpu")
    assert f"stage-3 eval config: field 'seed': expected an integer in [0, 2**63 - 1], got {seed}" in err


@pytest.mark.parametrize(
    "field,value",
    [("env.rewards.body_pos.weight", "1e308"), ("ppo.value_loss_coef", "inf"), ("ppo.entropy_coef", "nan")],
)
def test_a_weight_that_would_overflow_is_refused_naming_the_field(field, value, tmp_path):
    err = one_line("train.py", *TINY1, f"{field}={value}", f"run_dir={tmp_path}/run")
    assert f"train config: field '{field}': expected a finite number of magnitude <= 1e+12" in err
    assert not (tmp_path / "run").exists()


def test_a_stage3_coefficient_that_would_overflow_is_refused():
    err = one_line("train.py", *TINY3, "prior_checkpoint=x.pt", "post_training.kl_coef=1e308")
    assert "stage-3 train config: field 'post_training.kl_coef': expected a finite number of magnitude <= 1e+12" in err


def test_a_run_dir_name_too_long_for_the_file_system_is_one_line(tmp_path):
    err = one_line("train.py", *TINY1, f"run_dir={tmp_path}/{'r' * 300}")
    assert "run_dir" in err and "is 300 bytes, over the file system's limit of 255 bytes for one name" in err


def test_an_output_name_too_long_is_refused_before_the_rollout(tmp_path, monkeypatch):
    """250 bytes pass NAME_MAX but not the report's temp file ``.<name>.<pid>.tmp``: the report would be lost."""
    import chip.eval.tracking as tracking

    def rollout(*a, **k):
        raise AssertionError("the rollout started")

    monkeypatch.setattr(tracking, "evaluate_tracking", rollout)
    name = "e" * 245 + ".json"
    err = one_line("eval.py", "stage=1", f"checkpoint={COMMITTED}", "device=cpu", f"output={tmp_path}/{name}")
    assert "eval output" in err and "with its temp file's '.' and '.<pid>.tmp', over the file system's limit" in err
    err = one_line(
        "eval.py", "stage=1", f"checkpoint={COMMITTED}", "device=cpu", f"output={tmp_path}/{'e' * 300}/e.json"
    )
    assert "is 300 bytes, over the file system's limit of 255 bytes" in err


def interrupted(script: str, *argv: str, after_s: float = 0.0, marker: str | None = None) -> tuple[int, str]:
    """(exit code, stderr) of ``python scripts/<script> ARGV`` started with SIGINT at its default action (as from
    a terminal, whatever this process inherited), sent SIGINT ``after_s`` seconds after its start or once
    ``marker`` shows on its stderr."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    p = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "scripts" / script), *argv],
        cwd=REPO_ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    err = b""
    try:
        if marker is not None:
            while marker.encode() not in err:
                chunk = os.read(p.stderr.fileno(), 65536)
                assert chunk, f"exited before {marker!r}: {err.decode(errors='replace')[-2000:]}"
                err += chunk
        time.sleep(after_s)
        p.send_signal(signal.SIGINT)
        err += p.communicate(timeout=120)[1]
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return p.returncode, err.decode(errors="replace")


def test_sigint_during_the_imports_is_one_line_and_exit_130(tmp_path):
    for script, argv in (
        ("eval.py", ["stage=1", f"checkpoint={COMMITTED}", "device=cpu"]),
        ("train.py", [*TINY1, f"run_dir={tmp_path}/run"]),
    ):
        code, err = interrupted(script, *argv, after_s=1.0)  # the first output comes after ~5 s of imports
        assert code == 130 and classify(1, err) == "one line", err[-3000:]
        assert "error: interrupted (SIGINT)" in err
    assert not (tmp_path / "run").exists()


def test_sigint_mid_eval_is_one_line_and_writes_no_report(tmp_path):
    from chip.motion.synthetic import write_synthetic_corpus

    out = tmp_path / "e.json"
    corpus = write_synthetic_corpus(tmp_path / "corpus", ("trashcan",), 2, 20.0)  # a clean clone has no data/corpus
    code, err = interrupted(
        "eval.py",
        "stage=1",
        f"checkpoint={COMMITTED}",
        "device=cpu",
        "num_envs=2",
        "num_episodes=2",
        "horizon_s=20",
        f"corpus={corpus}",
        f"output={out}",
        marker="evaluating:",
        after_s=0.5,
    )
    assert code == 130 and classify(1, err) == "one line", err[-3000:]
    assert "error: interrupted (SIGINT); the eval report was not written" in err and not out.exists()


def resaved(src, dst, kind: str, edit) -> str:
    """A copy of checkpoint ``src`` at ``dst`` with ``edit(state)`` applied, re-saved (so its content hash matches)."""
    from chip.utils.checkpoint import load_checkpoint, save_checkpoint

    ckpt = load_checkpoint(src, kind)
    edit(ckpt)
    meta = ("schema_version", "kind", "content_sha256", "config", "config_yaml", "iteration")
    dst.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(dst, {k: v for k, v in ckpt.items() if k not in meta}, ckpt["config"], kind, ckpt["iteration"])
    return str(dst)


def transposed(state: dict) -> dict:
    return {k: v.t().contiguous() if getattr(v, "ndim", 0) == 2 else v for k, v in state.items()}


@pytest.fixture(scope="module")
def stage1_run(tmp_path_factory) -> tuple[str, list[str]]:
    """A 1-iteration Stage-I run: (its model_0.pt, the train arguments that resume it)."""
    from chip.motion.synthetic import write_synthetic_corpus

    root = tmp_path_factory.mktemp("stage1_run")
    args = [*TINY1, f"corpus={write_synthetic_corpus(root / 'corpus', ('trashcan',), 1, 1.0)}"]
    code, _, err = run_here("train.py", *args, f"run_dir={root / 'run'}")
    assert code == 0, err[-3000:]
    return str(root / "run" / "model_0.pt"), args


def swap_moments(ckpt: dict) -> None:
    for state in ckpt["optimizer_state_dict"]["state"].values():
        state.update(transposed(state))


@pytest.mark.parametrize("case", ["critic-less", "swapped", "swapped moments"])
def test_a_stage1_resume_checkpoint_without_critic_or_with_swapped_shapes_is_one_line(case, stage1_run, tmp_path):
    src, args = stage1_run
    if case == "swapped moments":  # Adam's state: torch's load_state_dict takes it; the first step would fail
        bad = resaved(src, tmp_path / "a" / "model_0.pt", "chip.stage1", swap_moments)
        want = [f"checkpoint {bad}: optimizer_state_dict 'exp_avg' of parameter "]
    elif case == "critic-less":
        bad = resaved(src, tmp_path / "a" / "model_0.pt", "chip.stage1", lambda c: c.pop("critic_state_dict"))
        want = [f"checkpoint {bad}: critic_state_dict missing or empty; a resume needs"]
    else:
        bad = resaved(
            src,
            tmp_path / "a" / "model_0.pt",
            "chip.stage1",
            lambda c: c.update(actor_state_dict=transposed(c["actor_state_dict"])),
        )
        want = [f"checkpoint {bad}: its weights do not fit the model this run builds: size mismatch for ", "(and "]
    err = one_line("train.py", *args, f"resume={bad}")
    assert all(w in err for w in want), err
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["model_0.pt"]  # nothing trained or saved


def test_a_policy_only_export_as_resume_is_one_line_naming_the_checkpoints(stage1_run):
    """``resume=policy.pt`` (an export without critic or optimizer): one line naming the run's model_*.pt files."""
    _, args = stage1_run
    err = one_line("train.py", *args, f"resume={COMMITTED}")
    assert f"{COMMITTED} is a policy-only export (no critic/optimizer); resume from one of" in err, err


@pytest.fixture(scope="module")
def stage2_checkpoint(tmp_path_factory) -> str:
    from test_stage3_cli import tiny_stage2_checkpoint

    return str(tiny_stage2_checkpoint(tmp_path_factory.mktemp("stage2")))


@pytest.fixture(scope="module")
def stage3_run(stage2_checkpoint, tmp_path_factory) -> str:
    run = tmp_path_factory.mktemp("stage3_run") / "run"
    code, _, err = run_here("train.py", *TINY3, f"prior_checkpoint={stage2_checkpoint}", f"run_dir={run}")
    assert code == 0, err[-3000:]
    return str(run / "model_0.pt")


@pytest.mark.parametrize("case", ["critic-less", "swapped critic", "swapped policy"])
def test_a_stage3_resume_checkpoint_without_critic_or_with_swapped_shapes_is_one_line(case, stage3_run, tmp_path):
    dst = tmp_path / "a" / "model_0.pt"
    if case == "critic-less":
        bad = resaved(stage3_run, dst, "chip.stage3", lambda c: c.pop("critic_state_dict"))
        want = "critic_state_dict missing or empty; a resume needs"
    elif case == "swapped critic":
        bad = resaved(
            stage3_run, dst, "chip.stage3", lambda c: c.update(critic_state_dict=transposed(c["critic_state_dict"]))
        )
        want = "its weights do not fit the model this run builds: size mismatch for"
    else:
        bad = resaved(
            stage3_run, dst, "chip.stage3", lambda c: c.update(policy_state_dict=transposed(c["policy_state_dict"]))
        )
        want = "'policy_state_dict' does not fit the prior its config describes (size mismatch for"
    err = one_line("train.py", *TINY3, f"resume={bad}")
    assert f"checkpoint {bad}: {want}" in err, err
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["model_0.pt"]


@pytest.fixture(scope="module")
def stage2_run(tmp_path_factory) -> tuple[str, list[str]]:
    """A 1-iteration Stage-II run: (its model_0.pt, the train arguments that resume it)."""
    from test_user_errors import TINY2

    from chip.motion.synthetic import write_synthetic_corpus

    root = tmp_path_factory.mktemp("stage2_run")
    args = [*TINY2, f"corpus={write_synthetic_corpus(root / 'corpus', ('locomotion', 'trashcan'), 1, 1.0)}"]
    code, _, err = run_here("train.py", *args, f"run_dir={root / 'run'}")
    assert code == 0, err[-3000:]
    return str(root / "run" / "model_0.pt"), args


@pytest.mark.parametrize("case", ["prior-less", "swapped student", "swapped moments"])
def test_a_stage2_resume_checkpoint_without_a_part_or_with_swapped_shapes_is_one_line(case, stage2_run, tmp_path):
    src, args = stage2_run
    dst = tmp_path / "a" / "model_0.pt"
    if case == "prior-less":
        bad, want = resaved(src, dst, "chip.stage2", lambda c: c.pop("prior_state_dict")), "prior_state_dict missing"
    elif case == "swapped student":
        bad = resaved(
            src, dst, "chip.stage2", lambda c: c.update(student_state_dict=transposed(c["student_state_dict"]))
        )
        want = "Stage-II weights do not fit the models their configs describe (size mismatch for"
    else:
        bad, want = resaved(src, dst, "chip.stage2", swap_moments), "optimizer_state_dict 'exp_avg' of parameter"
    err = one_line("train.py", *args, f"resume={bad}")
    assert f"checkpoint {bad}: {want}" in err, err
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["model_0.pt"]


BAD_SCHEMAS = [  # (edit of the stored context_schema, what the line says)
    (
        lambda s: {**s, "names": ["height", "bogus"]},
        "field 'context_schema.names': expected distinct names among ['height', 'bps', 'prox', 'human_goal', "
        "'object_goal', 'text'], got ['height', 'bogus']",
    ),
    (lambda s: {**s, "colour": [3]}, "field 'context_schema': unknown keys ['colour'], expected keys among ['height',"),
    (lambda s: "height,bps", "field 'context_schema': expected a dict of the keys ['height', 'bps'"),
    (
        lambda s: {**s, "height": [-1, 16]},
        "field 'context_schema.height': expected a shape of positive integers, got [-1, 16]",
    ),
]


@pytest.mark.parametrize("i", range(len(BAD_SCHEMAS)))
def test_a_bad_context_schema_names_the_field_and_the_expected_values(i, stage2_checkpoint, tmp_path):
    edit, want = BAD_SCHEMAS[i]
    bad = resaved(
        stage2_checkpoint,
        tmp_path / "model_0.pt",
        "chip.stage2",
        lambda c: c.update(context_schema=edit(c["context_schema"])),
    )
    err = one_line("train.py", *TINY3, f"prior_checkpoint={bad}", f"run_dir={tmp_path / 'run'}")
    assert f"checkpoint {bad}: {want}" in err, err
    if i == 0:  # eval of the pretrained prior reads it the same way
        err = one_line(
            "eval.py",
            "stage=3",
            "task=navigation",
            f"prior_checkpoint={bad}",
            "device=cpu",
            f"output={tmp_path / 'e.json'}",
        )
        assert want in err, err


GUARDED = """
import os, signal, time
from chip.utils.sigint import sigint_is_one_line
with sigint_is_one_line("nothing written"):
    try:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(2)
    except KeyboardInterrupt:  # what numpy's import does with an interrupt that lands inside it
        raise RecursionError("maximum recursion depth exceeded") from None
print("finished")
"""


@pytest.mark.parametrize("inherited", [signal.SIG_DFL, signal.SIG_IGN])
def test_an_interrupt_that_surfaces_as_another_exception_is_still_one_line(inherited):
    """The SIGINT landing inside an import (seen as a RecursionError from numpy's): one line, exit 130; a process
    that inherited SIGINT ignored (a background start) keeps ignoring it and finishes."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    out = subprocess.run(
        [sys.executable, "-c", GUARDED],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=lambda: signal.signal(signal.SIGINT, inherited),
    )
    if inherited == signal.SIG_DFL:
        assert (out.returncode, out.stderr, out.stdout) == (130, "error: interrupted (SIGINT); nothing written\n", "")
    else:
        assert (out.returncode, out.stdout) == (0, "finished\n"), out.stderr


def test_a_checkpoint_of_another_schema_version_is_one_line_naming_both(tmp_path):
    """No upgrade path: a checkpoint whose ``schema_version`` is not the current one is refused by the shared
    loader (``chip.utils.checkpoint.load_checkpoint``), the file and both versions named."""
    import torch

    from chip.utils.checkpoint import SCHEMA_VERSION

    ckpt = torch.load(COMMITTED, map_location="cpu", weights_only=True)
    ckpt["schema_version"] = SCHEMA_VERSION + 1  # outside the content hash: only the version differs
    torch.save(ckpt, tmp_path / "policy.pt")
    err = one_line("eval.py", "stage=1", "expert=trashcan", f"checkpoint={tmp_path}/policy.pt", "device=cpu")
    versions = f"field 'schema_version' is {SCHEMA_VERSION + 1}, expected {SCHEMA_VERSION}"
    assert f"checkpoint {tmp_path}/policy.pt: {versions}" in err
