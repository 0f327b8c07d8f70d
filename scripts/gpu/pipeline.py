#!/usr/bin/env python
"""The resumable GPU pipeline runner (issue 23; docs/pipeline.md).

    python scripts/gpu/pipeline.py plan                       # what would run next, from checkpoints/MANIFEST.json
    BUDGET_S=540 OUT=$OUT CORPUS=data/corpus python scripts/gpu/pipeline.py run     # on a GPU host
    python scripts/gpu/pipeline.py unpack DIR                 # here: validate a run's output, apply it to checkpoints/

``run`` reads env vars (all optional): BUDGET_S (540), OUT (/tmp/out), WORK (/tmp/chip_pipeline), CORPUS
(data/corpus), DEVICE (cuda), NUM_ENVS (4096), MAX_STEP_S (0 = all that is left), EVAL_RESERVE_S (100),
MIN_STEP_S (90: no step starts with less training time),
SAVE_EVERY_S (60), ONLY / SKIP (comma-separated step keys such as stage1/hsi, or stages such as stage1),
RESTART (step keys whose committed policy has no resumable state and may be replaced by a fresh run),
TRAIN_ARGS (extra train.py overrides), EVAL_ARGS (extra eval.py overrides of the baselines' evaluations), CHIP_COMMIT
(the commit, when the host has no .git).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).absolute().parents[2]  # not resolve(): a symlinked scripts/ keeps its checkout
sys.path.insert(0, str(REPO))

from chip.pipeline.manifest import MANIFEST_FILE, Manifest  # noqa: E402
from chip.pipeline.plan import plan  # noqa: E402
from chip.pipeline.results import print_unpack, unpack_outputs  # noqa: E402
from chip.pipeline.runner import RunnerConfig, run_pipeline  # noqa: E402


def _keys(var: str) -> tuple[str, ...]:
    return tuple(k for k in os.environ.get(var, "").replace(" ", ",").split(",") if k)


def _commit() -> str:
    if os.environ.get("CHIP_COMMIT"):
        return os.environ["CHIP_COMMIT"]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, capture_output=True, text=True
        ).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _device_name(device: str) -> str:
    try:
        import torch

        if device.startswith("cuda") and torch.cuda.is_available():
            return torch.cuda.get_device_name(0)
    except ImportError:
        pass
    return device


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("plan", "run", "unpack"):
        print(__doc__)
        return 2
    if argv[0] == "plan":
        steps, notes = plan(Manifest.load(REPO / "checkpoints" / MANIFEST_FILE), only=_keys("ONLY"), skip=_keys("SKIP"))
        for n in notes:
            print(f"  {n}")
        for i, s in enumerate(steps):
            print(f"{i + 1}. {s.key}: {s.why}")
        return 0
    if argv[0] == "unpack":
        if len(argv) != 2:
            print("error: usage: scripts/gpu/pipeline.py unpack DIR", file=sys.stderr)
            return 2
        return print_unpack(unpack_outputs, Path(argv[1]), REPO)
    env = os.environ.get
    device = env("DEVICE", "cuda")
    cfg = RunnerConfig(
        repo=REPO,
        out=Path(env("OUT", "/tmp/out")),
        work=Path(env("WORK", "/tmp/chip_pipeline")),
        corpus=env("CORPUS", "data/corpus"),
        device=device,
        num_envs=int(env("NUM_ENVS", "4096")),
        budget_s=float(env("BUDGET_S", "540")),
        max_step_s=float(env("MAX_STEP_S", "0")),
        eval_reserve_s=float(env("EVAL_RESERVE_S", "100")),
        min_step_s=float(env("MIN_STEP_S", "90")),
        save_every_s=float(env("SAVE_EVERY_S", "60")),
        only=_keys("ONLY"),
        skip=_keys("SKIP"),
        restart=_keys("RESTART"),
        train_args=tuple(env("TRAIN_ARGS", "").split()),
        eval_args=tuple(env("EVAL_ARGS", "").split()),
        commit=_commit(),
        device_name=_device_name(device),
    )
    run_pipeline(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
