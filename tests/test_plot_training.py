"""scripts/plot_training.py: every scalar tag of a run (any stage) is read back exactly, grouped in a fixed order,
drawn one panel each; a resumed run's re-logged steps keep the newest value; bad runs are one error line."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from PIL import Image

ROOT = Path(__file__).parents[1]
_spec = importlib.util.spec_from_file_location("plot_training", ROOT / "scripts" / "plot_training.py")
plot_training = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plot_training)

# tags as the three stages log them (chip.stages.stage1 / stage2 / stage3), values exact in float32
STAGE_TAGS = [
    "Train/mean_reward",
    "Train/mean_episode_length",
    *[f"Reward/term{i}" for i in range(6)],
    "Error/body_pos",
    "Termination/any",
    "Stage2/perplexity",
    "Stage2/codes_used",
    "Stage3/kl_prior",
    "Task/success",
    "Perf/total_fps",
    "Custom/thing",
    "lonely",
]


def write_run(run: Path, tags: list[str], steps: range, offset: float = 0.0) -> None:
    from torch.utils.tensorboard import SummaryWriter

    w = SummaryWriter(str(run))
    for s in steps:
        for k, tag in enumerate(tags):
            w.add_scalar(tag, k + 0.25 * s + offset, s)
    w.close()


def test_reads_every_tag_exactly_and_keeps_the_newest_value_of_a_resumed_step(tmp_path):
    run = tmp_path / "run"
    write_run(run, STAGE_TAGS, range(0, 5))
    import time

    time.sleep(1.1)  # a second event file (a resumed run): a later name, steps 3..6 again with other values
    write_run(run, STAGE_TAGS, range(3, 7), offset=100.0)
    scalars = plot_training.load_scalars(run)
    assert set(scalars) == set(STAGE_TAGS)
    k = STAGE_TAGS.index("Stage2/perplexity")
    steps, values = scalars["Stage2/perplexity"]
    assert steps == [0, 1, 2, 3, 4, 5, 6]
    assert values == [k + 0.0, k + 0.25, k + 0.5, k + 100.75, k + 101.0, k + 101.25, k + 101.5]


def test_groups_in_the_documented_order():
    groups = plot_training.grouped_tags(STAGE_TAGS)
    assert [g for g, _ in groups] == [
        "Train",
        "Task",
        "Reward",
        "Error",
        "Termination",
        "Stage2",
        "Stage3",
        "Perf",
        "Custom",
        "other",
    ]
    assert dict(groups)["Train"] == ["Train/mean_episode_length", "Train/mean_reward"]
    assert dict(groups)["other"] == ["lonely"]
    assert [g for g, _ in plot_training.grouped_tags(STAGE_TAGS, ["Stage2", "Reward"])] == ["Reward", "Stage2"]


def test_draws_one_panel_per_tag_in_group_rows(tmp_path):
    runs = [{t: ([0, 1, 2], [1.0, 2.0, 3.0]) for t in STAGE_TAGS}, {"Reward/term0": ([0, 5], [0.0, 1.0])}]
    groups = plot_training.grouped_tags(STAGE_TAGS)
    out = tmp_path / "img" / "curves.png"
    drawn = plot_training.plot_runs(runs, ["a", "b"], groups, out)
    assert drawn["panels"] == [t for _, tags in groups for t in tags] and len(drawn["panels"]) == len(STAGE_TAGS)
    assert drawn["rows"] == 11  # Reward has 6 tags: 2 rows of 5; the 9 other groups one row each
    pos = drawn["positions"]
    assert len(set(pos.values())) == len(STAGE_TAGS)  # no two curves share a panel
    assert pos["Train/mean_reward"] == (0, 1) and pos["Task/success"] == (1, 0)
    assert pos["Reward/term4"] == (2, 4) and pos["Reward/term5"] == (3, 0) and pos["Error/body_pos"] == (4, 0)
    width, height = Image.open(out).size
    assert (width, height) == (round(3.3 * 5 * 90), round(2.4 * 11 * 90))


def test_cli_default_output_and_one_line_errors(tmp_path, capsys):
    run = tmp_path / "stage1"
    write_run(run, ["Reward/a", "Loss/b"], range(3))
    assert plot_training.main([str(run)]) == 0
    assert (run / "curves.png").is_file() and "2 curves in 2 groups (Reward, Loss)" in capsys.readouterr().out
    empty = tmp_path / "empty"
    empty.mkdir()
    for argv, expected in (
        ([str(empty)], "no TensorBoard event file"),
        ([str(tmp_path / "nope")], "not a directory"),
        ([str(run), "--groups", "Stage2"], "groups found: ['Loss', 'Reward']"),
        ([str(run), "--labels", "x", "y"], "2 labels for 1 runs"),
    ):
        assert plot_training.main(argv) == 1
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and expected in err, err
