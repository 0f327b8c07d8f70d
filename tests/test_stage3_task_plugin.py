"""A fourth Stage-III task added in the tests alone: its command + typed config here, its yaml in
``tests/fixtures/task_plugin/task/``; ``eval.py stage=3 task=keep_away`` then runs end to end with no edit
elsewhere (no branching on task names in the env, the eval's outcome or its table)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from chip.envs.tasks.command import NAV, EpisodeEnd, Placement, TaskCommand
from chip.envs.tasks.config import base_terminations, shared_penalties
from chip.envs.tasks.registry import TaskConfig, register_task, task_class, task_config
from chip.envs.term_config import TermConfig

FIXTURES = Path(__file__).parent / "fixtures" / "task_plugin"


@dataclass
class KeepAwayConfig(TaskConfig):
    episode_length_s: float = 0.1
    distance: list[float] = field(default_factory=lambda: [1.0, 2.0])  # the region to avoid, from the start [m]
    rewards: dict = field(
        default_factory=lambda: {
            "nav_improve": TermConfig("chip.envs.tasks.terms:nav_improve", weight=-1.0),
            **shared_penalties(),
        }
    )
    terminations: dict = field(default_factory=base_terminations)
    table_column: str = "Keep away"
    report_collisions: bool = False


@register_task("keep_away", KeepAwayConfig)
class KeepAwayCommand(TaskCommand):
    """Stay out of a target region 1-2 m away: success = never entered it and no fall (the opposite of
    navigation's, so an eval that used navigation's metric instead of the task's would be seen)."""

    uses_objects = False
    start_phase = NAV

    def place(self, env_ids, points, admissible, clearance, generator) -> Placement:
        return self.place_navigation(points, admissible, generator, self.task_cfg.distance)

    def outcome(self, ep: EpisodeEnd) -> tuple[torch.Tensor, torch.Tensor]:
        return ~ep.reached & ~ep.fell, ep.d_nav


def test_the_fourth_task_is_registered_with_its_typed_config():
    assert task_class("keep_away") is KeepAwayCommand
    cfg = task_config("keep_away", {"episode_length_s": 0.5})
    assert isinstance(cfg, KeepAwayConfig) and cfg.episode_length_s == 0.5 and "nav_improve" in cfg.rewards
    with pytest.raises(ValueError, match="task_cfg of task='keep_away'"):
        task_config("keep_away", {"nav_distance": [1.0, 2.0]})  # not a field of its config
    ep = EpisodeEnd(
        torch.tensor([True, False, False]),
        torch.tensor([0.1, 0.3, 2.0]),
        torch.zeros(3),
        torch.tensor([False, False, True]),
        0.15,
    )
    assert KeepAwayCommand.outcome(None, ep)[0].tolist() == [False, True, False]


def test_eval_runs_the_fourth_task_from_its_yaml(tmp_path):
    """``task=keep_away`` through the Hydra group (the fixture dir on the search path) → a full Stage-III
    evaluation of the pretrained prior: its episode length, its placement, its success metric, its table column."""
    from hydra import compose, initialize_config_dir
    from test_stage3_cli import tiny_stage2_checkpoint

    from chip import CONFIGS_DIR
    from chip.stages import run
    from chip.stages.stage3_config import register_stage3_configs

    prior = tiny_stage2_checkpoint(tmp_path / "stage2")
    register_stage3_configs()
    out = tmp_path / "keep_away.json"
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        cfg = compose(
            config_name="eval_stage3",
            overrides=[
                f"hydra.searchpath=[file://{FIXTURES}]",
                "stage=3",
                "task=keep_away",
                f"prior_checkpoint={prior}",
                "device=cpu",
                "num_envs=2",
                "num_episodes=2",
                "scenes=[room_000]",
                f"output={out}",
            ],
        )
    assert cfg.task == "keep_away" and OmegaConf.get_type(cfg.task_cfg) is KeepAwayConfig  # its yaml's node
    report = run(cfg, "eval")
    assert report["task"] == "keep_away" and report["episode_length_s"] == 0.1
    assert report["summary"]["episodes"] == 2 and all(e["steps"] == 5 for e in report["episodes"])  # 0.1 s / 0.02 s
    for e in report["episodes"]:  # its placement (target ≥ 1 m away, not reachable in 0.1 s) and its own metric
        assert 0.9 < e["dist_m"] < 2.1 and not e["nav_reached"]
        assert e["success"] == (not e["fell"])
    assert report["summary"]["succ_pct"] == 100.0 - report["summary"]["fail_pct"]
    assert "| Method | Keep away: Succ. ↑ | Dist. ↓ | Fail. ↓ |" in out.with_suffix(".md").read_text()


@pytest.mark.parametrize("task", ["navigation", "relocation", "compositional"])
def test_each_builtin_task_yaml_only_selects_its_typed_config(task):
    """configs/task/<task>.yaml selects the task's node and states no value: the composed ``task_cfg`` has the
    typed config's type and fields, all unset, and yields the dataclass defaults (one place for a default)."""
    import yaml
    from hydra import compose, initialize_config_dir

    from chip import CONFIGS_DIR
    from chip.stages.stage3 import typed_task_config
    from chip.stages.stage3_config import register_stage3_configs

    doc = yaml.safe_load((CONFIGS_DIR / "task" / f"{task}.yaml").read_text())
    assert doc == {"defaults": [{"/task_cfg": task}], "task": task}
    register_stage3_configs()
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        node = compose(config_name="train_stage3", overrides=["stage=3", f"task={task}"]).task_cfg
    assert OmegaConf.get_type(node) is task_class(task).config_cls
    assert all(OmegaConf.is_missing(node, k) for k in node)
    assert typed_task_config(task, node) == task_config(task)
