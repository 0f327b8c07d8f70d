#!/usr/bin/env python
"""Learning curves (PNG) from CHIP run directories' TensorBoard events.

    python scripts/plot_training.py RUN_DIR [RUN_DIR ...] --out docs/img/stage1_curves.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

PANELS = (
    ("Train/mean_reward", "mean episode return"),
    ("Train/mean_episode_length", "mean episode length [steps]"),
    ("Error/body_pos", "tracked-body position error [m]"),
    ("Perf/total_fps", "env steps / s"),
)


def load_scalars(run: Path) -> dict[str, tuple[list[int], list[float]]]:
    """Every scalar tag of a run directory: tag -> (steps, values)."""
    if not any(run.glob("events.out.tfevents.*")):
        raise FileNotFoundError(f"{run}: no TensorBoard event file (events.out.tfevents.*) in this directory")
    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: ([e.step for e in acc.Scalars(t)], [e.value for e in acc.Scalars(t)]) for t in acc.Tags()["scalars"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--labels", nargs="*", help="one label per run (default: directory names)")
    ap.add_argument("--out", type=Path, default=Path("docs/img/stage1_curves.png"))
    args = ap.parse_args()
    labels = args.labels or [r.name for r in args.runs]
    if len(labels) != len(args.runs):
        ap.error(f"{len(labels)} labels for {len(args.runs)} runs")
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.2))
    for run, label in zip(args.runs, labels):
        scalars = load_scalars(run)
        for ax, (tag, title) in zip(axes, PANELS):
            if tag in scalars:
                ax.plot(*scalars[tag], label=label)
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("iteration")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
