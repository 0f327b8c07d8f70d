"""``scripts/tables.py`` (chip.baselines.tables): Wilson intervals, every cell "not run" with its commands when
no report exists, seeds pooled when they do, a report of the wrong task refused, a foreign output kept."""

from __future__ import annotations

import json

import pytest
from cli import run_script as cli

from chip.baselines.tables import MARKER, render, runs, tables, wilson


def report(task: str, split: str, successes: list[bool], device: str = "cuda:0", dist: float = 0.5) -> dict:
    """A Stage-III eval report of episodes with these successes (the fields the tables read)."""
    n = len(successes)
    return {
        "kind": "chip.eval.stage3",
        "task": task,
        "split": split,
        "device": device,
        "protocol": "full",
        "summary": {
            "episodes": n,
            "succ_pct": 100.0 * sum(successes) / n,
            "dist_m": dist,
            "coll": 0.1,
            "fail_pct": 10.0,
        },
        "episodes": [{"success": s} for s in successes],
    }


def test_wilson_interval():
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson(100, 100)[1] == 1.0 and wilson(100, 100)[0] == pytest.approx(0.9630, abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)


def test_every_cell_not_run_names_its_commands(tmp_path):
    text = render(tmp_path / "none", (0,), "no GPU hold yet")
    assert text.startswith(MARKER)
    cells = sum(len(by) for t in tables() for _, by in t.rows)  # (row, task) groups
    assert text.count("not run [r") == cells == 9 + 4 + 12
    for rid, run in runs().items():
        assert f"`{rid}`" in text and f"- eval: `{run.eval.split(' output=')[0]} output=" in text
        for cmd in run.train:
            assert f"- train: `{cmd}`" in text
    assert text.count("- not run (no GPU hold yet)") == len(runs()) == 20
    assert (
        "python scripts/train.py stage=3 task=navigation prior_checkpoint=$STAGE2 max_iterations=1000 seed={seed}"
        " run_dir=runs/tables/chip_kl0_navigation_s{seed} post_training.kl_coef=0" in text
    )
    assert "python scripts/eval.py task=relocation stage=3 prior_checkpoint=$STAGE2 split=train" in text


def test_seeds_pool_and_one_report_fills_every_table_that_names_its_run(tmp_path):
    res = tmp_path / "res"
    res.mkdir()
    (res / "chip_navigation_s0.json").write_text(json.dumps(report("navigation", "train", [True] * 6 + [False] * 4)))
    (res / "chip_navigation_s1.json").write_text(
        json.dumps(report("navigation", "train", [True] * 4 + [False] * 6, dist=1.5))
    )
    text = render(res, (0, 1, 2))
    lo, hi = wilson(10, 20)
    cell = f"50.0 ({100 * lo:.1f}–{100 * hi:.1f}) [r7]"
    rows = [line for line in text.splitlines() if cell in line]
    assert [r.split(" | ")[0] for r in rows] == ["| CHIP", "| In-distribution (40 rooms)", "| Full"]
    assert "| 50.0 (29.9–70.1) [r7] | 1.00 | 0.10 | 10.0 |" in rows[0]  # Dist: the episode mean of both seeds
    assert (
        "- result: 20 episodes over seeds [0, 1] on cuda:0 (full); Succ. 50.0 % (95 % Wilson 29.9–70.1 %, "
        "10/20); seeds [2] not run (no GPU hold yet)" in text
    )


def test_wrong_report_refused_and_foreign_output_kept(tmp_path):
    res = tmp_path / "res"
    res.mkdir()
    (res / "tokenhsi_relocation_s0.json").write_text(json.dumps(report("navigation", "train", [True])))
    out = cli("tables.py", f"results_dir={res}", f"output={tmp_path / 't.md'}", full_error=False)
    assert out.returncode == 1 and "expected task=relocation split=train" in out.stderr
    notes = tmp_path / "notes.md"
    notes.write_text("mine")
    out = cli("tables.py", f"results_dir={tmp_path / 'none'}", f"output={notes}")
    assert out.returncode == 1 and "was not written by scripts/tables.py" in out.stderr and notes.read_text() == "mine"
    out = cli("tables.py", "seeds=x")
    assert out.returncode == 1 and out.stderr.startswith("error: seeds='x'")
