"""Issue 29 §2 for Stages II and III: a resume never overwrites newer checkpoints, applies this run's learning
rate, continues the random streams; a Stage-III resume keeps the Stage-II checkpoint it came from.

Tiny CPU runs built like ``test_stage2_cli.py`` / ``test_stage3_cli.py`` (their fixtures), in-process."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir

from chip import CONFIGS_DIR
from chip.stages import run, stage2, stage3
from chip.stages.stage3_config import register_stage3_configs
from chip.utils.checkpoint import OutputExists, load_checkpoint
from tests.test_stage2_cli import TINY as TINY2
from tests.test_stage2_cli import compose_stage2, corpus, experts  # noqa: F401 (fixtures)
from tests.test_stage3_cli import TINY as TINY3
from tests.test_stage3_cli import tiny_stage2_checkpoint

register_stage3_configs()


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def _spy_restore(monkeypatch, module) -> list[bool]:
    """Record what ``restore_rng_state`` returned in ``module`` (True: the checkpoint's streams were restored)."""
    real, got = module.restore_rng_state, []

    def spy(*args):
        got.append(real(*args))
        return got[-1]

    monkeypatch.setattr(module, "restore_rng_state", spy)
    return got


def test_stage2_resume_never_overwrites_and_continues_lr_and_random_streams(
    corpus,  # noqa: F811 (the imported fixture)
    experts,  # noqa: F811
    tmp_path,
    monkeypatch,
):
    r1, r2 = tmp_path / "r1", tmp_path / "r2"
    base = [f"experts={experts}", f"corpus={corpus}", *TINY2]
    run(compose_stage2(*base, f"run_dir={r1}"), "train")  # model_0, model_1
    assert "rng_state" in load_checkpoint(r1 / "model_1.pt", stage2.CHECKPOINT_KIND)
    before = _files(r1)
    no_sizes = [a for a in base if not a.startswith(("student.", "prior."))]
    with pytest.raises(OutputExists, match=r"its run has newer checkpoints \(model_1.pt\)"):
        run(compose_stage2(*no_sizes, f"resume={r1 / 'model_0.pt'}", "max_iterations=1"), "train")
    assert _files(r1) == before
    restored = _spy_restore(monkeypatch, stage2)
    run(
        compose_stage2(
            *no_sizes,
            f"resume={r1 / 'model_1.pt'}",
            f"run_dir={r2}",
            "max_iterations=1",
            "distill.learning_rate=0.0001",
        ),
        "train",
    )
    assert restored == [True]  # the checkpoint's streams, not the seed's
    resumed = load_checkpoint(r2 / "model_2.pt", stage2.CHECKPOINT_KIND)
    assert all(g["lr"] == 0.0001 for g in resumed["optimizer_state_dict"]["param_groups"])  # applied, not ignored
    assert resumed["config"]["distill"]["learning_rate"] == 0.0001
    with pytest.raises(OutputExists, match=r"holds newer checkpoints \(model_2.pt\)"):  # another run's dir
        run(compose_stage2(*no_sizes, f"resume={r1 / 'model_0.pt'}", f"run_dir={r2}", "max_iterations=1"), "train")


def compose_stage3(*overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return compose(config_name="train_stage3", overrides=["stage=3", "task=navigation", *overrides])


def test_stage3_resume_keeps_its_stage2_checkpoint_and_never_overwrites(tmp_path, monkeypatch):
    s2 = tiny_stage2_checkpoint(tmp_path / "stage2")
    r1, r2 = tmp_path / "r1", tmp_path / "r2"
    run(compose_stage3(f"prior_checkpoint={s2}", f"run_dir={r1}", *TINY3, "save_interval=1"), "train")
    first = load_checkpoint(r1 / "model_1.pt", stage3.CHECKPOINT_KIND)
    assert first["stage2_checkpoint"] == str(s2) and "rng_state" in first
    before = _files(r1)
    with pytest.raises(OutputExists, match=r"its run has newer checkpoints \(model_1.pt\)"):
        run(compose_stage3(f"resume={r1 / 'model_0.pt'}", *TINY3, "max_iterations=1"), "train")
    assert _files(r1) == before
    restored = _spy_restore(monkeypatch, stage3)
    run(
        compose_stage3(
            f"resume={r1 / 'model_1.pt'}",
            f"run_dir={r2}",
            *TINY3,
            "max_iterations=1",
            "post_training.learning_rate=0.00001",
        ),
        "train",
    )
    assert restored == [True]
    resumed = load_checkpoint(r2 / "model_2.pt", stage3.CHECKPOINT_KIND)
    assert resumed["stage2_checkpoint"] == str(s2)  # not "None": the resume passed no prior_checkpoint=
    assert yaml.safe_load((r2 / "config.yaml").read_text())["prior_checkpoint"] == str(s2)
    assert all(g["lr"] == 0.00001 for g in resumed["optimizer_state_dict"]["param_groups"])
    # resumed once more (from the resumed run): still the original Stage-II checkpoint
    run(compose_stage3(f"resume={r2 / 'model_2.pt'}", *TINY3, "max_iterations=1"), "train")
    assert load_checkpoint(r2 / "model_3.pt", stage3.CHECKPOINT_KIND)["stage2_checkpoint"] == str(s2)
