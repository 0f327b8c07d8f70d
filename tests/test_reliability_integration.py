"""The wiring of the integration pass: held-out real clips in Stage-I eval (and never in training), content
hashes in every checkpoint, Stage II's run-dir and eval-output guards, the bare-argument CLI error, atomic
videos. Each test was run against a deliberately broken version of its code (docs/reliability.md)."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from cli import run_script
from hydra import compose, initialize_config_dir

from chip import CONFIGS_DIR, REPO_ROOT
from chip.motion.synthetic import write_synthetic_corpus
from chip.stages import run
from chip.stages.config import register_configs, validate_eval_config, validate_stage2_config
from chip.stages.stage1 import CHECKPOINT_KIND
from chip.utils.checkpoint import CheckpointError, OutputExists, load_checkpoint, save_checkpoint
from chip.utils.config import ConfigError
from chip.utils.content_hash import CONTENT_HASH_KEY

register_configs()
HELD = "locomotion_01"  # a fake reserved clip: listed in the synthetic corpus.yaml's heldout list


def config(name: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    """Three locomotion clips; ``locomotion_01`` is reserved by the corpus.yaml ``heldout`` list."""
    root = write_synthetic_corpus(tmp_path_factory.mktemp("corpus"), ("locomotion",), 3, 2.0)
    spec = {"sources": [{"name": "locomotion", "path": "locomotion/", "weight": 1.0, "heldout": [HELD]}]}
    (root / "corpus.yaml").write_text(yaml.safe_dump(spec))
    return root


@pytest.fixture(scope="module")
def trained(corpus, tmp_path_factory):
    """A one-iteration Stage-I locomotion run on ``corpus`` (its run dir and the setup output)."""
    run_dir = tmp_path_factory.mktemp("run") / "r"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        run(
            config(
                "train",
                "stage=1",
                "expert=locomotion",
                "num_envs=2",
                "max_iterations=1",
                "device=cpu",
                "ppo.hidden_dims=[16]",
                "log_git_diff=false",
                f"corpus={corpus}",
                f"run_dir={run_dir}",
            ),
            "train",
        )
    return run_dir, stdout.getvalue()


# ------------------------------------------------------------------------------------------- held-out split
def test_training_never_sees_the_reserved_clip_and_real_heldout_eval_reports_only_it(trained, tmp_path):
    run_dir, stdout = trained
    assert "clips=2 " in stdout  # locomotion_00 and _02: the reserved clip left out of training
    policy = run_dir / "policy.pt"
    held = run(
        config(
            "eval",
            "stage=1",
            "expert=locomotion",
            f"checkpoint={policy}",
            "split=real_heldout",
            "device=cpu",
            "horizon_s=1.0",
        ),
        "eval",
    )
    assert held["split"] == "real_heldout" and held["clips"] == [HELD] and held["num_episodes"] == 1
    assert [e["clip"] for e in held["episodes"]] == [HELD]
    assert json.loads((run_dir / "eval_locomotion_real_heldout.json").read_text())["split"] == "real_heldout"
    train = run(
        config(
            "eval",
            "stage=1",
            "expert=locomotion",
            f"checkpoint={policy}",
            "device=cpu",
            "horizon_s=1.0",
            f"output={tmp_path / 'train.json'}",
        ),
        "eval",
    )
    assert train["split"] == "train" and sorted(train["clips"]) == ["locomotion_00", "locomotion_02"]
    assert HELD not in {e["clip"] for e in train["episodes"]}


def test_eval_split_is_validated_and_training_refuses_real_heldout(corpus, tmp_path):
    with pytest.raises(ConfigError) as e:
        validate_eval_config(config("eval", "split=real"))
    assert "field 'split': expected one of ['train', 'real_heldout'], got 'real'" in str(e.value)
    with pytest.raises(ConfigError) as e:
        run(
            config(
                "train",
                "stage=1",
                "expert=locomotion",
                "split=real_heldout",
                "device=cpu",
                "num_envs=2",
                "max_iterations=1",
                f"corpus={corpus}",
                f"run_dir={tmp_path / 'r'}",
            ),
            "train",
        )
    assert "field 'split': training uses only split=train" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "r").exists()  # refused before any work
    s2 = config("train_stage2", "stage=2", "num_envs=4", "split=real_heldout")
    with pytest.raises(ConfigError, match="stage-2 train config: field 'split': training uses only split=train"):
        validate_stage2_config(s2)


# ------------------------------------------------------------------------------------------- content hash
def test_every_stage1_checkpoint_is_hashed_and_a_corrupted_finite_copy_is_refused(trained, tmp_path):
    run_dir, _ = trained
    for name in ("model_0.pt", "policy.pt"):
        ckpt = load_checkpoint(run_dir / name, CHECKPOINT_KIND)
        assert len(ckpt[CONTENT_HASH_KEY]) == 64
    raw = torch.load(run_dir / "model_0.pt", weights_only=True)
    key = next(k for k, v in raw["actor_state_dict"].items() if v.is_floating_point() and v.numel() > 1)
    raw["actor_state_dict"][key] = raw["actor_state_dict"][key] + 1e-3  # still finite, still loads as weights
    bad = tmp_path / "model_0.pt"
    torch.save(raw, bad)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(bad, CHECKPOINT_KIND)
    assert str(bad) in str(e.value) and "sha256" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(CheckpointError, match="does not match its sha256"):  # eval refuses it too
        run(
            config(
                "eval",
                "stage=1",
                "expert=locomotion",
                f"checkpoint={bad}",
                "device=cpu",
                f"output={tmp_path / 'e.json'}",
            ),
            "eval",
        )
    del raw[CONTENT_HASH_KEY]  # a file from before hashes: loads unverified
    torch.save(raw, bad)
    assert load_checkpoint(bad, CHECKPOINT_KIND)["iteration"] == 0


def test_hash_is_written_for_any_kind_and_committed_checkpoints_still_load(tmp_path):
    path = save_checkpoint(tmp_path / "x.pt", {"w": torch.arange(3.0)}, {"a": 1}, "chip.other", 4)
    assert CONTENT_HASH_KEY in load_checkpoint(path, "chip.other")
    raw = torch.load(path, weights_only=True)
    raw["config"]["a"] = 2  # a change outside the tensors counts too
    torch.save(raw, path)
    with pytest.raises(CheckpointError, match=str(path)):
        load_checkpoint(path, "chip.other")
    committed = sorted((REPO_ROOT / "checkpoints").glob("*/policy.pt"))
    assert committed
    for p in committed:
        assert load_checkpoint(p, CHECKPOINT_KIND)["actor_state_dict"]


# ------------------------------------------------------------------------------------------- run setup
def test_cpu_runs_do_not_announce_a_gpu_kernel_compile(trained):
    _, stdout = trained
    assert "[stage1] collecting the first rollout; then one report per iteration" in stdout
    assert "compiles its kernels" not in stdout


def test_non_finite_loss_is_a_one_line_user_error(monkeypatch, capsys):
    import chip.stages as stages
    from chip.stages.run_control import NonFiniteLoss

    def boom(cfg, mode):
        raise NonFiniteLoss("stage2: non-finite training values in iteration 3: {'bc': nan}")

    monkeypatch.setattr(stages, "run", boom)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit) as e:
        stages.run_cli(None, "train")
    assert e.value.code == 1
    assert capsys.readouterr().err == "error: stage2: non-finite training values in iteration 3: {'bc': nan}\n"


def test_stage2_num_envs_auto_is_in_the_schema_and_resolved_before_validation():
    from chip.stages.run_control import announce_setup

    cfg = config("train_stage2", "stage=2", "device=cpu")
    assert cfg.num_envs == 0 and cfg.allow_missing_experts is False
    with pytest.raises(ConfigError, match="field 'num_envs'"):
        validate_stage2_config(cfg)  # 0 is auto, never a valid resolved value
    cfg.num_envs = announce_setup("stage2", cfg, "cpu", num_steps_per_env=cfg.distill.num_steps_per_env)[0]
    assert cfg.num_envs == 64
    validate_stage2_config(cfg)


# ------------------------------------------------------------------------------------------- Stage II guards
def test_stage2_fresh_run_into_a_run_dir_with_a_run_is_refused(tmp_path):
    corpus = write_synthetic_corpus(tmp_path / "c", ("locomotion", "trashcan"), 1, 1.0)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.yaml").write_text("old: run\n")
    tiny = [
        "num_envs=2",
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
    cfg = config(
        "train_stage2", "stage=2", "experts=checkpoints", f"corpus={corpus}", f"run_dir={run_dir}", "device=cpu", *tiny
    )
    with pytest.raises(OutputExists, match="already holds a run"):
        run(cfg, "train")
    assert sorted(p.name for p in run_dir.iterdir()) == ["config.yaml"]  # nothing written, nothing locked


def test_stage2_eval_output_of_another_kind_is_refused_before_anything_loads(tmp_path):
    other = save_checkpoint(tmp_path / "model_3.pt", {"w": torch.zeros(1)}, {}, "chip.stage2", 3)
    before = other.read_bytes()
    cfg = config("eval_stage2", "stage=2", f"checkpoint={tmp_path / 'missing.pt'}", f"output={other}", "device=cpu")
    with pytest.raises(OutputExists, match="is a CHIP 'chip.stage2' file"):  # not "checkpoint does not exist"
        run(cfg, "eval")
    assert other.read_bytes() == before
    kindless = tmp_path / "eval_stage2.json"  # a Stage-II report without its ``kind`` field: not replaced either
    kindless.write_text(json.dumps({"checkpoint": "x", "teachers": [], "tracking": {}, "prior_accuracy": {}}))
    cfg.output = str(kindless)
    with pytest.raises(OutputExists, match="eval_stage2.json exists and is not a file this command wrote"):
        run(cfg, "eval")


# ------------------------------------------------------------------------------------------- CLI + video
@pytest.mark.parametrize("script", ["train.py", "eval.py"])
def test_unquoted_path_with_spaces_is_one_error_line(script, tmp_path):
    out = run_script(script, "stage=1", f"corpus={tmp_path}/my", "clips", full_error=False)
    assert out.returncode == 1
    assert out.stderr == (
        f"error: argument 'clips' is not key=value; if it belongs to 'corpus={tmp_path}/my' "
        f"(a path with spaces), quote it: corpus='{tmp_path}/my clips'\n"
    )


def _recorder():
    from chip.eval.video import VideoRecorder

    rec = VideoRecorder.__new__(VideoRecorder)  # no GL context needed: frames are given
    rec.ok, rec.reason, rec.frames = True, "", [np.zeros((4, 4, 3), np.uint8)] * 2
    return rec


def test_video_is_written_to_a_temp_file_and_renamed(tmp_path, monkeypatch):
    import chip.eval.video as video

    target = tmp_path / "eval.mp4"
    target.write_bytes(b"previous video")
    written = []

    def killed_ffmpeg(cmd, input, check):
        Path(cmd[-1]).write_bytes(b"half a video")
        written.append(cmd[-1])
        raise subprocess.CalledProcessError(1, cmd)

    monkeypatch.setattr(video.shutil, "which", lambda name: "/usr/bin/ffmpeg")
    monkeypatch.setattr(video.subprocess, "run", killed_ffmpeg)
    with pytest.raises(subprocess.CalledProcessError):
        _recorder().save(target, 50.0)
    assert target.read_bytes() == b"previous video" and written[0] != str(target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.mp4"]  # the partial temp file is gone

    def ffmpeg(cmd, input, check):
        assert cmd[-3:-1] == ["-f", "mp4"]  # the temp name has no .mp4 suffix: the format is named
        Path(cmd[-1]).write_bytes(b"\x00\x00\x00\x18ftypmp42 new video")

    monkeypatch.setattr(video.subprocess, "run", ffmpeg)
    assert _recorder().save(target, 50.0) == target
    assert target.read_bytes().endswith(b"new video") and sorted(p.name for p in tmp_path.iterdir()) == ["eval.mp4"]
