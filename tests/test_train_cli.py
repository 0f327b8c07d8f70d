"""End-to-end Stage-I CLI: train → checkpoint → eval → resume, plus the clear-error paths."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
import torch
from cli import run_script
from hydra import compose, initialize_config_dir

from chip import CONFIGS_DIR
from chip.motion.synthetic import write_synthetic_corpus
from chip.stages import run
from chip.stages.config import register_configs
from chip.stages.stage1 import CHECKPOINT_KIND, check_compatible
from chip.utils.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

register_configs()


def cli(script: str, *overrides: str) -> subprocess.CompletedProcess:
    out = run_script(script, *overrides)
    assert out.returncode == 0, f"{script} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out


def config(name: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    return write_synthetic_corpus(tmp_path_factory.mktemp("corpus"), ("trashcan", "locomotion"), 2, 2.0)


def test_train_eval_resume_end_to_end(corpus, tmp_path):
    run_dir = tmp_path / "run"
    cli(
        "train.py",
        "stage=1",
        "expert=trashcan",
        "num_envs=4",
        "max_iterations=2",
        "device=cpu",
        f"corpus={corpus}",
        f"run_dir={run_dir}",
    )
    ckpt = load_checkpoint(run_dir / "model_1.pt", CHECKPOINT_KIND)
    assert ckpt["iteration"] == 1 and ckpt["config"]["expert"] == "trashcan"
    groups = ckpt["optimizer_state_dict"]["param_groups"]  # the optimizer that trained, not the config echo
    assert groups and all(g["weight_decay"] == 1e-6 for g in groups)  # AdamW's own default is 1e-2
    assert (run_dir / "config.yaml").read_text().count("expert: trashcan") == 1
    assert list(run_dir.glob("events.out.tfevents*")), "no TensorBoard log"
    assert (run_dir / "policy.pt").stat().st_size < 4e6

    out = tmp_path / "eval.json"
    res = cli(
        "eval.py",
        "stage=1",
        "expert=trashcan",
        f"checkpoint={run_dir / 'policy.pt'}",
        "device=cpu",
        "num_envs=2",
        "horizon_s=1.0",
        f"output={out}",
        "video=true",
        f"video_path={tmp_path / 'v.mp4'}",
    )
    report = json.loads(out.read_text())
    if "video" in report:  # a GL backend was available: MP4 (ffmpeg) or GIF fallback with frames
        assert Path(report["video"]).stat().st_size > 1000
    else:  # no GL backend: skipped with a clear message, evaluation still complete
        assert "[video] skipped: no OpenGL backend" in res.stdout
    assert report["num_episodes"] == 2 and report["iteration"] == 1
    for key in ("success_rate", "fall_rate", "mean_body_pos_error_m", "mean_anchor_error_m"):
        assert 0.0 <= report[key] < 10.0, key
    assert all(0 < e["steps"] <= 50 for e in report["episodes"])  # 1 s horizon at 50 Hz

    cli(
        "train.py",
        "stage=1",
        "expert=trashcan",
        "num_envs=4",
        "max_iterations=1",
        "device=cpu",
        f"corpus={corpus}",
        f"resume={run_dir / 'model_1.pt'}",
    )
    resumed = load_checkpoint(run_dir / "model_2.pt", CHECKPOINT_KIND)
    assert resumed["iteration"] == 2  # continued the iteration counter
    step = lambda c: max(int(s["step"]) for s in c["optimizer_state_dict"]["state"].values())  # noqa: E731
    assert step(resumed) > step(ckpt)  # optimizer state carried over, not restarted
    norm = "obs_normalizer.count"
    assert int(resumed["actor_state_dict"][norm]) > int(ckpt["actor_state_dict"][norm])


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_each_stage_dispatches_to_its_module(stage, monkeypatch):
    import importlib
    from types import SimpleNamespace

    module = importlib.import_module(f"chip.stages.stage{stage}")
    monkeypatch.setattr(module, "train", lambda cfg: ("train", cfg.stage))
    monkeypatch.setattr(module, "evaluate", lambda cfg: ("eval", cfg.stage))
    cfg = SimpleNamespace(stage=stage)
    assert run(cfg, "train") == ("train", stage) and run(cfg, "eval") == ("eval", stage)
    with pytest.raises(ValueError, match="expected 'train' or 'eval'"):
        run(cfg, "export")


def test_unknown_stage_and_expert_list_choices(corpus):
    with pytest.raises(ValueError, match=r"valid stages: \[1, 2, 3\]"):
        run(config("train", "stage=7"), "train")
    from hydra.errors import MissingConfigException

    with pytest.raises(MissingConfigException, match=r"(?s)expert/dustbin.*Available options.*locomotion.*trashcan"):
        config("train", "stage=1", "expert=dustbin", f"corpus={corpus}", "device=cpu")  # the config group
    bad = config("train", "stage=1", f"corpus={corpus}", "device=cpu")
    bad.expert = "dustbin"  # past Hydra (a programmatic config): the stage still names the valid experts
    with pytest.raises(KeyError, match="available experts: .*'locomotion'.*'trashcan'"):
        run(bad, "train")


def test_expert_config_group_has_one_file_per_expert():
    from chip import CONFIGS_DIR
    from chip.motion.categories import EXPERTS

    assert sorted(p.stem for p in (CONFIGS_DIR / "expert").glob("*.yaml")) == sorted(EXPERTS)
    for name in EXPERTS:
        assert config("train", "stage=1", f"expert={name}").expert == name
        assert config("eval", "stage=1", f"expert={name}").expert == name
    assert config("train", "stage=1").expert == "trashcan"  # the group's default = the schema's


def test_missing_corpus_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="motion corpus .* not found.*make_data.py"):
        run(config("train", "stage=1", "expert=trashcan", f"corpus={tmp_path / 'nope'}", "device=cpu"), "train")


def test_corpus_without_the_experts_clips_lists_categories(corpus):
    with pytest.raises(ValueError, match=r"no clips for expert 'woodchair'.*present: \['locomotion', 'trashcan'\]"):
        run(config("train", "stage=1", "expert=woodchair", f"corpus={corpus}", "device=cpu"), "train")


def test_checkpoint_from_another_config_is_rejected(tmp_path):
    ckpt = {
        "config": {"expert": "locomotion", "ppo": {"hidden_dims": [512, 256, 128]}},
        "obs_schema": {"a": {"terms": ["a"], "size": 1}},
    }
    run_config = {"expert": "trashcan", "ppo": {"hidden_dims": [256, 256]}}
    with pytest.raises(CheckpointError, match="expert: checkpoint 'locomotion' vs this run 'trashcan'") as e:
        check_compatible(ckpt, run_config, {"a": {"terms": ["a"], "size": 1}}, "x.pt")  # the schema fits
    assert "hidden_dims" in str(e.value) and "pass expert=locomotion" in str(e.value)
    path = save_checkpoint(tmp_path / "m.pt", {"actor_state_dict": {}}, ckpt["config"], CHECKPOINT_KIND, 3)
    with pytest.raises(CheckpointError, match="Stage-I 'locomotion' expert, not 'trashcan'"):
        run(config("eval", "stage=1", "expert=trashcan", f"checkpoint={path}", "device=cpu"), "eval")
    with pytest.raises(CheckpointError, match="field 'kind'"):
        load_checkpoint(path, "chip.stage2")
    with pytest.raises(CheckpointError, match="does not exist; checkpoints in .*m.pt"):
        load_checkpoint(tmp_path / "model_9.pt", CHECKPOINT_KIND)


def test_killed_write_leaves_last_good_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "model_1.pt"
    save_checkpoint(path, {"w": torch.ones(3)}, {"expert": "trashcan"}, CHECKPOINT_KIND, 1)
    partial = []

    def killed(src, _dst):
        partial.append((Path(src), Path(src).stat().st_size > 0))  # fully written, not yet renamed
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, {"w": torch.zeros(3)}, {"expert": "trashcan"}, CHECKPOINT_KIND, 2)
    monkeypatch.undo()
    ckpt = load_checkpoint(path, CHECKPOINT_KIND)
    assert ckpt["iteration"] == 1 and torch.equal(ckpt["w"], torch.ones(3))
    # the writer's partial file is hidden (.model_1.pt.<pid>.tmp, never a model_*.pt) and removed on the kill
    assert partial == [(tmp_path / f".model_1.pt.{os.getpid()}.tmp", True)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model_1.pt"]


def test_setup_line_names_device_backend_and_auto_scale(capsys):
    from chip.stages.run_control import CPU_NUM_ENVS, announce_setup

    cfg = config("train", "stage=1", "device=cpu")
    assert cfg.num_envs == 0  # the default means auto
    num_envs, line = announce_setup("stage1", cfg, "cpu")
    assert num_envs == CPU_NUM_ENVS == 64 and cfg.num_envs == 0  # returned, the config left as composed
    assert "device=cpu (requested)" in line and "sim backend=mujoco (auto: C MuJoCo" in line
    assert "num_envs=64 (auto for the CPU; num_envs=N overrides)" in line and line in capsys.readouterr().out
    cfg = config("train", "stage=1", "device=cpu", "num_envs=8", "env.sim_backend=warp")
    num_envs, line = announce_setup("stage1", cfg, "cpu")
    assert num_envs == 8 and "num_envs=8 (requested)" in line and "sim backend=warp (requested)" in line
