"""A fourth Stage-III task added in the tests alone: its command + typed config here, its yaml in
``tests/fixtures/task_plugin/task/``; ``eval.py stage=3 task=hold_position`` then runs end to end with no edit
elsewhere (no branching on task names in the env, the eval's outcome or its table)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest
import torch

from chip.envs.tasks.command import NAV, EpisodeEnd, Placement, TaskCommand
from chip.envs.tasks.config import base_terminations, shared_penalties
from chip.envs.tasks.registry import TaskConfig, register_task, task_class, task_config
from chip.envs.terms import TermConfig

FIXTURES = Path(__file__).parent / "fixtures" / "task_plugin"


@dataclass
class HoldPositionConfig(TaskConfig):
    episode_length_s: float = 2.0
    rewards: dict = field(default_factory=lambda: {"nav_pos": TermConfig(weight=1.0), **shared_penalties()})
    terminations: dict = field(default_factory=base_terminations)
    table_column: str = "Hold pos."
    report_collisions: bool = False


@register_task("hold_position", HoldPositionConfig)
class HoldPositionCommand(TaskCommand):
    """Stay where the episode started: the target is the start; success = still within the radius, no fall."""

    uses_objects = False
    start_phase = NAV

    def place(self, env_ids, points, admissible, clearance, generator) -> Placement:
        plan = self.place_navigation(points, admissible, generator)
        plan.target = torch.cat((plan.start, torch.zeros_like(plan.start[:, :1])), -1)
        return plan

    def outcome(self, ep: EpisodeEnd) -> tuple[torch.Tensor, torch.Tensor]:
        return (ep.d_nav < ep.radius) & ~ep.fell, ep.d_nav


def test_the_fourth_task_is_registered_with_its_typed_config():
    assert task_class("hold_position") is HoldPositionCommand
    cfg = task_config("hold_position", {"episode_length_s": 0.5})
    assert isinstance(cfg, HoldPositionConfig) and cfg.episode_length_s == 0.5 and "nav_pos" in cfg.rewards
    with pytest.raises(ValueError, match="task_cfg of task='hold_position'"):
        task_config("hold_position", {"nav_distance": [1.0, 2.0]})  # not a field of its config
    ep = EpisodeEnd(torch.tensor([False, False]), torch.tensor([0.1, 0.3]), torch.zeros(2), torch.tensor([False, False]), 0.15)
    assert HoldPositionCommand.outcome(None, ep)[0].tolist() == [True, False]


def test_eval_runs_the_fourth_task_from_its_yaml(tmp_path):
    """``task=hold_position`` through the Hydra group (the fixture dir on the search path) → a full Stage-III
    evaluation of the pretrained prior: its episode length, its success metric, its table column."""
    from hydra import compose, initialize_config_dir
    from test_stage3_cli import tiny_stage2_checkpoint

    from chip import CONFIGS_DIR
    from chip.stages import run
    from chip.stages.stage3_config import register_stage3_configs

    prior = tiny_stage2_checkpoint(tmp_path / "stage2")
    register_stage3_configs()
    out = tmp_path / "hold.json"
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        cfg = compose(config_name="eval_stage3", overrides=[f"hydra.searchpath=[file://{FIXTURES}]", "stage=3",
                      "task=hold_position", f"prior={prior}", "device=cpu", "num_envs=2", "num_episodes=2",
                      "scenes=[room_000]", f"output={out}"])  # fmt: skip
    assert cfg.task == "hold_position" and cfg.task_cfg.episode_length_s == 0.1  # from its yaml
    report = run(cfg, "eval")
    assert report["task"] == "hold_position" and report["episode_length_s"] == 0.1
    assert report["summary"]["episodes"] == 2 and all(e["steps"] == 5 for e in report["episodes"])  # 0.1 s / 0.02 s
    for e in report["episodes"]:  # the task's own metric: Dist = the final base → start distance
        assert e["success"] == (e["dist_m"] < 0.15 and not e["fell"])
    assert "| Method | Hold pos.: Succ. ↑ | Dist. ↓ | Fail. ↓ |" in out.with_suffix(".md").read_text()


@pytest.mark.parametrize("task", ["navigation", "relocation", "compositional"])
def test_each_builtin_task_yaml_states_its_config_defaults(task):
    """configs/task/<task>.yaml lists the task's scalar fields with the typed config's defaults (no drift)."""
    import dataclasses

    import yaml

    from chip import CONFIGS_DIR

    doc = yaml.safe_load((CONFIGS_DIR / "task" / f"{task}.yaml").read_text())
    cfg = task_config(task)
    want = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name not in ("rewards", "terminations")}
    assert doc["task"] == task and doc["task_cfg"] == want
