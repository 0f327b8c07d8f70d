#!/usr/bin/env python
"""Learning curves (PNG) from CHIP run directories' TensorBoard events, any stage, no TensorBoard needed:

    python scripts/plot_training.py RUN_DIR [RUN_DIR ...] [--out PNG] [--labels A B] [--groups Reward Error]

Every scalar tag found is drawn, one small panel per tag, one row block per tag group (the part before '/'),
groups in ``GROUP_ORDER`` (Stage I: Train, Reward, Error, Termination, Loss, Policy, Perf; Stage II: Stage2 —
losses, codebook perplexity and usage; Stage III: Task, Stage3 — KL to the prior, ...), then any other group
alphabetically. Several runs are overlaid (one colour per run). ``--groups`` keeps only the named groups.
Default ``--out``: RUN_DIR/curves.png (of the first run). Errors print one ``error:`` line and exit 1.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

GROUP_ORDER = ("Train", "Task", "Reward", "Error", "Termination", "Stage2", "Stage3", "Loss", "Policy", "Perf")
COLUMNS = 5

Scalars = dict[str, tuple[list[int], list[float]]]  # tag -> (steps, values)


def load_scalars(run: Path) -> Scalars:
    """Every scalar tag of a run directory (all its event files, in step order): tag -> (steps, values)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    if not run.is_dir():
        raise FileNotFoundError(f"{run}: not a directory (pass a run directory written by scripts/train.py)")
    if not any(run.glob("events.out.tfevents.*")):
        raise FileNotFoundError(f"{run}: no TensorBoard event file (events.out.tfevents.*) in this directory")
    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    out = {}
    for tag in acc.Tags()["scalars"]:
        by_step = {e.step: e.value for e in acc.Scalars(tag)}  # a resumed run re-logs a step: the last one wins
        steps = sorted(by_step)
        out[tag] = (steps, [by_step[s] for s in steps])
    return out


def group_of(tag: str) -> str:
    return tag.split("/", 1)[0] if "/" in tag else "other"


def grouped_tags(tags: set[str] | list[str], keep: list[str] | None = None) -> list[tuple[str, list[str]]]:
    """[(group, sorted tags)] in ``GROUP_ORDER``, then the other groups alphabetically; ``keep``: only those."""
    groups: dict[str, list[str]] = {}
    for tag in tags:
        groups.setdefault(group_of(tag), []).append(tag)
    rank = {g: i for i, g in enumerate(GROUP_ORDER)}
    order = sorted(groups, key=lambda g: (rank.get(g, len(rank)), g))
    if keep is not None:
        order = [g for g in order if g in keep]
    return [(g, sorted(groups[g])) for g in order]


def plot_runs(runs: list[Scalars], labels: list[str], groups: list[tuple[str, list[str]]], out: Path) -> dict:
    """Draw the panels; returns {"panels": [tag, ...] in drawing order, "positions": {tag: (row, column)},
    "rows": int}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sum(math.ceil(len(tags) / COLUMNS) for _, tags in groups)
    fig, axes = plt.subplots(rows, COLUMNS, figsize=(3.3 * COLUMNS, 2.4 * rows), squeeze=False)
    panels, positions, row = [], {}, 0
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for group, tags in groups:
        for i, tag in enumerate(tags):
            positions[tag] = (row + i // COLUMNS, i % COLUMNS)
            ax = axes[positions[tag]]
            for k, (scalars, label) in enumerate(zip(runs, labels)):
                if tag in scalars:
                    steps, values = scalars[tag]
                    ax.plot(
                        steps,
                        values,
                        color=colours[k % len(colours)],
                        lw=1.2,
                        label=label,
                        marker="." if len(steps) < 3 else None,
                    )
            ax.set_title(tag, fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            panels.append(tag)
        used = math.ceil(len(tags) / COLUMNS)
        for j in range(len(tags), used * COLUMNS):
            axes[row + j // COLUMNS, j % COLUMNS].axis("off")
        axes[row, 0].set_ylabel(group, fontsize=10, fontweight="bold")
        row += used
    for ax in axes[-1]:
        ax.set_xlabel("iteration", fontsize=8)
    if len(runs) > 1:
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="upper right", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return {"panels": panels, "positions": positions, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--labels", nargs="*", help="one label per run (default: directory names)")
    ap.add_argument("--groups", nargs="*", help="only these tag groups (e.g. Reward Error Stage2)")
    ap.add_argument("--out", type=Path, help="PNG path (default RUN_DIR/curves.png)")
    args = ap.parse_args(argv)
    labels = args.labels or [r.name for r in args.runs]
    try:
        if len(labels) != len(args.runs):
            raise ValueError(f"{len(labels)} labels for {len(args.runs)} runs")
        runs = [load_scalars(r) for r in args.runs]
        groups = grouped_tags(set().union(*runs), args.groups)
        if not groups:
            found = sorted({group_of(t) for s in runs for t in s})
            raise ValueError(f"no scalar to plot (groups asked: {args.groups}; groups found: {found})")
        out = args.out or args.runs[0] / "curves.png"
        drawn = plot_runs(runs, labels, groups, out)
    except (ValueError, FileNotFoundError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {out}: {len(drawn['panels'])} curves in {len(groups)} groups ({', '.join(g for g, _ in groups)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
