"""Issue 22: no command replaces what it did not create, a fresh run never mixes with an old one, unwritable
outputs and a full disk are one line before (or instead of) lost work."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from fs_probe import unwritable_dir
from hydra import compose, initialize_config_dir

from chip import CONFIGS_DIR, REPO_ROOT
from chip.motion.synthetic import write_synthetic_corpus
from chip.stages import run
from chip.stages.config import register_configs
from chip.stages.stage1 import CHECKPOINT_KIND, EVAL_KIND
from chip.utils.checkpoint import (
    VIDEO_KIND,
    OutputExists,
    WriteFailed,
    atomic_write_bytes,
    check_writable_dir,
    load_checkpoint,
    refuse_existing_run,
    refuse_to_replace,
    save_checkpoint,
    written_kind,
)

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
COMMITTED = REPO_ROOT / "checkpoints" / "trashcan" / "policy.pt"


def config(name: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    return write_synthetic_corpus(tmp_path_factory.mktemp("corpus"), ("trashcan",), 1, 1.0)


# ------------------------------------------------------------------------------------------- the helpers
def test_written_kind_reads_the_kind_field_and_video_magic(tmp_path):
    ckpt = save_checkpoint(tmp_path / "m.pt", {"w": torch.ones(1)}, {}, CHECKPOINT_KIND, 0)
    (tmp_path / "r.json").write_text(json.dumps({"kind": EVAL_KIND, "success_rate": 1.0}))
    (tmp_path / "c.yaml").write_text("kind: chip.corpus\nsources: []\n")
    (tmp_path / "v.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"\x00" * 16)
    (tmp_path / "v.gif").write_bytes(b"GIF89a" + b"\x00" * 16)
    (tmp_path / "notes.txt").write_text("my notes\n")
    assert written_kind(ckpt) == CHECKPOINT_KIND and written_kind(tmp_path / "r.json") == EVAL_KIND
    assert written_kind(tmp_path / "c.yaml") == "chip.corpus"
    assert written_kind(tmp_path / "v.mp4") == written_kind(tmp_path / "v.gif") == VIDEO_KIND
    assert written_kind(tmp_path / "notes.txt") is None and written_kind(tmp_path / "absent") is None


def test_refuse_to_replace_allows_only_its_own_kind(tmp_path):
    ckpt = save_checkpoint(tmp_path / "m.pt", {"w": torch.ones(1)}, {}, CHECKPOINT_KIND, 0)
    assert refuse_to_replace(tmp_path / "new.json", EVAL_KIND) == tmp_path / "new.json"  # absent: fine
    (tmp_path / "old.json").write_text(json.dumps({"kind": EVAL_KIND}))
    refuse_to_replace(tmp_path / "old.json", EVAL_KIND)  # its own kind: replaced
    with pytest.raises(OutputExists, match=f"eval output {ckpt} exists and is a CHIP 'chip.stage1' file") as e:
        refuse_to_replace(ckpt, EVAL_KIND, "eval output")
    assert "\n" not in str(e.value)
    (tmp_path / "notes.json").write_text('{"mine": 1}')
    with pytest.raises(OutputExists, match="not a file this command wrote"):
        refuse_to_replace(tmp_path / "notes.json", EVAL_KIND)
    with pytest.raises(OutputExists, match="is a directory"):
        refuse_to_replace(tmp_path, EVAL_KIND)
    (tmp_path / "old.json").write_text(json.dumps({"expert": "trashcan", "success_rate": 0.5, "episodes": []}))
    with pytest.raises(OutputExists, match="not a file this command wrote"):  # a report without kind: no exception
        refuse_to_replace(tmp_path / "old.json", EVAL_KIND)


def test_refuse_existing_run_names_the_files(tmp_path):
    refuse_existing_run(tmp_path / "absent")
    (tmp_path / ".lock").write_text("1 host")  # only a lock / temp files: not a run
    refuse_existing_run(tmp_path)
    (tmp_path / "model_3.pt").write_bytes(b"x")
    with pytest.raises(OutputExists, match=r"already holds a run \(model_3.pt\); pass resume="):
        refuse_existing_run(tmp_path)


def test_full_disk_during_a_checkpoint_write_is_one_line_and_keeps_the_old_file(tmp_path, monkeypatch):
    path = save_checkpoint(tmp_path / "model_1.pt", {"w": torch.ones(3)}, {}, CHECKPOINT_KIND, 1)

    def full(_fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(WriteFailed, match=f"{path}: no space left on device while writing it; any previous") as e:
        save_checkpoint(path, {"w": torch.zeros(3)}, {}, CHECKPOINT_KIND, 2)
    monkeypatch.undo()
    assert "\n" not in str(e.value) and e.value.errno == errno.ENOSPC
    assert load_checkpoint(path, CHECKPOINT_KIND)["iteration"] == 1  # old checkpoint intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model_1.pt"]  # no temp file left


def test_unwritable_targets_are_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(WriteFailed, match="run_dir .*file is a file, not a directory"):
        check_writable_dir(tmp_path / "file", "run_dir")
    with pytest.raises(WriteFailed, match="x.json: a file is in the way of a directory while writing it"):
        atomic_write_bytes(tmp_path / "file" / "x.json", b"{}")
    ro = unwritable_dir()
    with pytest.raises(WriteFailed, match=f"run_dir {ro} is not writable"):
        check_writable_dir(ro, "run_dir")
    with pytest.raises(WriteFailed, match=f"{ro / 'r.json'}: (permission denied|operation not permitted) while"):
        atomic_write_bytes(ro / "r.json", b"{}")


# ------------------------------------------------------------------------------------------- Stage I
def test_a_run_landing_between_the_check_and_the_lock_is_not_overwritten(tmp_path, corpus, monkeypatch):
    """Two fresh runs into one run_dir started together: the second to take the lock re-checks under it."""
    import chip.stages.stage1 as stage1
    from chip.utils.checkpoint import refuse_existing_run

    run_dir = tmp_path / "run"
    calls = []

    def racing_check(d, *a, **k):  # the first (unlocked) check passes, then the other run saves its model_0.pt
        calls.append(d)
        if len(calls) == 1:
            refuse_existing_run(d, *a, **k)
            Path(d).mkdir(parents=True, exist_ok=True)
            (Path(d) / "model_0.pt").write_bytes(b"the other run's checkpoint")
            return
        refuse_existing_run(d, *a, **k)

    monkeypatch.setattr(stage1, "refuse_existing_run", racing_check)
    with pytest.raises(OutputExists, match="already holds a run"):
        run(config("train", *TINY, f"corpus={corpus}", f"run_dir={run_dir}", "max_iterations=1"), "train")
    assert (run_dir / "model_0.pt").read_bytes() == b"the other run's checkpoint" and len(calls) == 2


def test_fresh_run_into_a_run_dir_with_a_run_is_refused(tmp_path, corpus):
    run_dir = tmp_path / "run"
    run(config("train", *TINY, f"corpus={corpus}", f"run_dir={run_dir}", "max_iterations=1"), "train")
    before = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()}
    with pytest.raises(OutputExists, match=f"run_dir {run_dir} already holds a run .*model_0.pt.*; pass resume="):
        run(config("train", *TINY, f"corpus={corpus}", f"run_dir={run_dir}", "max_iterations=1", "seed=3"), "train")
    assert {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()} == before  # nothing touched
    run(config("train", *TINY, f"corpus={corpus}", f"resume={run_dir / 'model_0.pt'}", "max_iterations=1"), "train")
    assert (run_dir / "model_1.pt").is_file()  # resuming into it is what run_dir is for


def test_run_dir_that_is_a_file_or_read_only_is_one_line(tmp_path, corpus):
    (tmp_path / "f").write_text("x")
    with pytest.raises(WriteFailed, match="run_dir .*f is a file, not a directory"):
        run(config("train", *TINY, f"corpus={corpus}", f"run_dir={tmp_path / 'f'}", "max_iterations=1"), "train")
    ro = unwritable_dir()
    with pytest.raises(WriteFailed, match=f"run_dir {ro / 'run'} is not writable"):
        run(config("train", *TINY, f"corpus={corpus}", f"run_dir={ro / 'run'}", "max_iterations=1"), "train")


def test_eval_output_pointing_at_a_checkpoint_is_refused_before_the_rollout(tmp_path):
    ckpt = tmp_path / "policy.pt"
    shutil.copy(COMMITTED, ckpt)
    before = ckpt.read_bytes()
    base = ["stage=1", "expert=trashcan", f"checkpoint={ckpt}", "device=cpu", f"corpus={tmp_path / 'no_corpus'}"]
    with pytest.raises(OutputExists, match=f"eval output {ckpt} exists and is a CHIP 'chip.stage1' file"):
        run(config("eval", *base, f"output={ckpt}"), "eval")  # refused before the (missing) corpus is even read
    with pytest.raises(OutputExists, match="video_path .*policy.pt exists"):
        run(config("eval", *base, "video=true", f"video_path={ckpt}"), "eval")
    assert ckpt.read_bytes() == before
    with pytest.raises(WriteFailed, match="eval output directory .* is not writable"):
        run(config("eval", *base, f"output={unwritable_dir() / 'r.json'}"), "eval")
    with pytest.raises(FileNotFoundError, match="motion corpus"):  # an own report is fine to replace: on to the corpus
        (tmp_path / "eval.json").write_text(json.dumps({"kind": EVAL_KIND}))
        run(config("eval", *base, f"output={tmp_path / 'eval.json'}"), "eval")
    committed = json.loads((COMMITTED.parent / "eval.json").read_text())
    assert next(iter(committed.items())) == ("kind", EVAL_KIND)  # as the eval writes it: first, then the report
    del committed["kind"]  # the committed report as it was before: a report without the field is not replaced
    (tmp_path / "kindless.json").write_text(json.dumps(committed))
    with pytest.raises(OutputExists, match="kindless.json exists and is not a file this command wrote"):
        run(config("eval", *base, f"output={tmp_path / 'kindless.json'}"), "eval")
