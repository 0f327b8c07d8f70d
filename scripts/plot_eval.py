#!/usr/bin/env python
"""Per-clip picture of Stage-I evaluation JSONs: how far into each clip the policy got, and why it stopped.

python scripts/plot_eval.py eval_locomotion.json eval_trashcan.json --out docs/img/stage1_eval.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLORS = {
    None: "tab:green",
    "body_position": "tab:orange",
    "object_position": "tab:red",
    "anchor_height": "tab:purple",
    "bad_world": "black",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reports", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    fig, axes = plt.subplots(len(args.reports), 1, figsize=(12, 2.6 * len(args.reports)), squeeze=False)
    for ax, path in zip(axes[:, 0], args.reports):
        r = json.loads(path.read_text())
        eps = r["episodes"]
        steps = [e["steps"] for e in eps]
        ax.bar(range(len(eps)), steps, color=[COLORS.get(e["termination"], "gray") for e in eps])
        ax.set_title(
            f"{r.get('expert', path.stem)}: success {100 * r['success_rate']:.0f} %, "
            f"MPJPE {r['mean_body_pos_error_m']:.3f} m (iteration {r.get('iteration')}; "
            f"{len(eps)} of {r.get('num_clips', len(eps))} clips, {r.get('horizon_s', '?')} s, "
            f"{r.get('device', '?')})",
            fontsize=10,
        )
        ax.set_ylabel("steps tracked")
        ax.set_xticks(range(len(eps)), [e["clip"].replace("_00", " ") for e in eps], rotation=90, fontsize=6)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in COLORS.values()]
    fig.legend(handles, ["clip end (success)" if k is None else k for k in COLORS], loc="upper right", fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
