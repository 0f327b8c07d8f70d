#!/usr/bin/env python
"""Stage-I PPO throughput of one ``torchrun`` launch (N ranks, ``--num-envs`` envs each), as JSON from rank 0.

    torchrun --standalone --nproc_per_node=N scripts/bench_multigpu.py --device cuda --num-envs 4096 \\
        --iterations 10 --output /tmp/multigpu_N.json

Each rank builds its env and ``ChipRunner`` exactly as ``train`` does under torchrun (``cuda:LOCAL_RANK``, seed
``seed + rank``, mini-batches sized for all ranks' envs, gradients all-reduced by rsl-rl); env steps/s counts
the envs of all ranks. Warm-up iterations (kernel compilation, CUDA-graph capture) are excluded; the ranks
meet at a barrier before and after the timed iterations. ``scripts/bench_multigpu.sh`` runs N = 1, 2, 4 and
writes ``docs/benchmarks/multigpu.json``. A synthetic corpus is used unless ``--corpus`` is given.
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path

import torch


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    if torch.distributed.is_initialized():
        torch.distributed.barrier()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--num-envs", type=int, default=4096, help="envs per rank")
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--expert", default="trashcan")
    p.add_argument("--corpus", default=None)
    p.add_argument("--output", default=None, help="JSON file written by rank 0 (default: print only)")
    args = p.parse_args()

    from omegaconf import OmegaConf

    from chip.algorithms.ppo import PPOConfig
    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.env import TrackingEnv
    from chip.motion.categories import expert_categories
    from chip.motion.library import MotionLibrary
    from chip.motion.synthetic import synthetic_clips
    from chip.stages.stage1 import ChipRunner, load_library, resolve_device, rsl_rl_config
    from chip.utils import distributed

    info = distributed.dist_info()
    device = resolve_device(args.device, info)
    with distributed.process_group(device, info):
        seed = distributed.seed_for_rank(0, info)
        torch.manual_seed(seed)
        if args.corpus:
            lib = load_library(args.corpus, args.expert, device)
        else:
            lib = MotionLibrary(synthetic_clips(expert_categories(args.expert), per_category=8, duration_s=10.0),
                                device, progress=False)  # fmt: skip
        env = TrackingEnv(TrackingEnvConfig(), lib, num_envs=args.num_envs, device=device, seed=seed)
        ppo = OmegaConf.structured(PPOConfig)
        train_cfg = rsl_rl_config(ppo, args.num_envs * info.world_size, save_interval=10**9)
        runner = ChipRunner(env, train_cfg, log_dir=None, device=device, run_config={}, log_git_diff=False)
        horizon = train_cfg["num_steps_per_env"]
        runner.learn(args.warmup)
        _sync(device)
        t0 = time.perf_counter()
        runner.learn(args.iterations)
        _sync(device)
        train_s = time.perf_counter() - t0
        steps = args.iterations * horizon * args.num_envs * info.world_size
        result = {
            "date": datetime.date.today().isoformat(),
            "device": torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu",
            "world_size": info.world_size,
            "backend": distributed.backend_for(device) if info.is_distributed else None,
            "num_envs_per_rank": args.num_envs,
            "num_envs_total": args.num_envs * info.world_size,
            "iterations": args.iterations,
            "warmup": args.warmup,
            "num_mini_batches": train_cfg["algorithm"]["num_mini_batches"],
            "train_s": round(train_s, 3),
            "env_steps_per_s": round(steps / train_s, 1),
            "torch": torch.__version__,
        }
        if info.is_main:
            print(json.dumps(result, indent=2))
            if args.output:
                Path(args.output).parent.mkdir(parents=True, exist_ok=True)
                Path(args.output).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
