#!/usr/bin/env python
"""Stage-I training throughput: env steps/s of PPO (collection + learning) and of the raw physics, as JSON.

    python scripts/bench_train.py --device cuda --num-envs 4096 --iterations 20 [--expert trashcan]
        [--corpus data/corpus] [--output docs/benchmarks/stage1_train.json]
    python scripts/bench_train.py --device cpu --num-envs 64 --output docs/benchmarks/cpu_backend_train.json
    torchrun --standalone --nproc_per_node=N scripts/bench_train.py --device cuda --num-envs 4096 --output F.json

Under ``torchrun`` every rank builds its env and ``ChipRunner`` exactly as ``train`` does (``cuda:LOCAL_RANK``,
seed ``seed + rank``, mini-batches sized for all ranks' envs, gradients all-reduced by rsl-rl); the PPO figure
counts the envs of all ranks (the ranks meet at a barrier before and after the timed iterations), the
collection and physics figures are rank 0's; rank 0 writes the JSON (``scripts/bench_multigpu.sh`` runs N = 1,
2, 4 and writes ``docs/benchmarks/multigpu.json``).

``--backends`` (default: mujoco and warp on the CPU, warp on CUDA) runs each sim backend in turn
(``env.sim_backend``) and reports them side by side with the CPU model. Without ``--corpus`` a synthetic corpus
(standing/walking clips of the expert's categories) is used, so it runs on a bare host. Warm-up iterations
(kernel compilation, CUDA-graph capture) are excluded. Correctness of the env's CUDA graphs is checked by
``scripts/gpu/check_cuda.py`` (graph vs eager on the same state), not here: two rollouts diverge chaotically
through resets, so their difference cannot tell a bug from float noise.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from pathlib import Path

import torch


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    if torch.distributed.is_initialized():
        torch.distributed.barrier()


def bench(backend: str, args, device: str, info) -> dict:
    """Throughput of one sim backend: PPO end to end (all ranks), collection only, raw ``sim.step`` (this rank)."""
    from omegaconf import OmegaConf

    from chip.algorithms.ppo import PPOConfig
    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.env import TrackingEnv
    from chip.motion.categories import expert_categories
    from chip.motion.library import MotionLibrary
    from chip.motion.synthetic import synthetic_clips
    from chip.stages.stage1 import ChipRunner, load_library, rsl_rl_config
    from chip.utils import distributed

    torch.manual_seed(distributed.seed_for_rank(0, info))
    torch.set_num_threads(args.torch_threads)  # the mujoco backend lowers it to 1 when it is built
    if args.corpus:
        lib = load_library(args.corpus, args.expert, device)
    else:
        lib = MotionLibrary(
            synthetic_clips(expert_categories(args.expert), per_category=8, duration_s=10.0), device, progress=False
        )
    cfg = TrackingEnvConfig()
    cfg.sim_backend = backend
    env = TrackingEnv(cfg, lib, num_envs=args.num_envs, device=device, seed=distributed.seed_for_rank(0, info))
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
    train_sps = args.iterations * horizon * args.num_envs * info.world_size / train_s

    # collection only: policy inference + env.step
    policy = runner.get_inference_policy(device)
    obs = env.get_observations()
    steps = args.iterations * horizon // 2
    with torch.inference_mode():
        for _ in range(horizon):
            obs, *_ = env.step(policy(obs))
        _sync(device)
        t0 = time.perf_counter()
        for _ in range(steps):
            obs, *_ = env.step(policy(obs))
        _sync(device)
    collect_sps = steps * args.num_envs / (time.perf_counter() - t0)

    # raw physics of the same world: sim.step only, constant PD targets
    sim = env.sim
    for _ in range(horizon):
        sim.step()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    _sync(device)
    physics_sps = steps * args.num_envs / (time.perf_counter() - t0)
    return {
        "backend": backend,
        "simulator": type(sim).__name__,
        "horizon": horizon,
        "torch_threads": torch.get_num_threads(),
        "num_mini_batches": train_cfg["algorithm"]["num_mini_batches"],
        "train_env_steps_per_s": round(train_sps),
        "collect_env_steps_per_s": round(collect_sps),
        "raw_physics_control_steps_per_s": round(physics_sps),
        "train_vs_raw_physics": round(train_sps / physics_sps, 3),
        "failure_counts": sim.failure_counts,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--expert", default="trashcan")
    p.add_argument("--corpus", default=None)
    p.add_argument(
        "--backends", nargs="+", default=None, help="sim backends (default: mujoco warp on cpu, warp on cuda)"
    )
    p.add_argument("--torch-threads", type=int, default=torch.get_num_threads(), help="before each backend is built")
    p.add_argument("--output", default=None, help="JSON file (default: print only)")
    args = p.parse_args()
    cpu = args.device == "cpu"
    backends = args.backends or (["mujoco", "warp"] if cpu else ["warp"])

    import subprocess

    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((line.split(":", 1)[1].strip() for line in lscpu.splitlines() if line.startswith("Model name")), "?")
    from chip.stages.run_control import training_device
    from chip.utils import distributed

    info = distributed.dist_info()
    device = training_device(args.device, info)
    name = torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu"
    result = {
        "device": name,
        "world_size": info.world_size,
        "num_envs_per_rank": args.num_envs,
        "torch": torch.__version__,
        "cpu": f"{model}, {os.cpu_count()} CPUs",
        "date": datetime.date.today().isoformat(),
        "command": "python scripts/bench_train.py " + " ".join(sys.argv[1:]),
        "expert": args.expert,
        "corpus": args.corpus or "synthetic",
        "num_envs": args.num_envs,
        "iterations": args.iterations,
        "load_average_at_start": os.getloadavg(),
        "results": [],
    }
    with distributed.process_group(device, info):
        if info.is_distributed:
            result["backend"] = distributed.backend_for(device)
        for backend in backends:
            result["results"].append(bench(backend, args, device, info))
            if info.is_main:
                print(json.dumps(result["results"][-1]), flush=True)
    result["load_average_at_end"] = os.getloadavg()
    text = json.dumps(result, indent=2)
    if not info.is_main:
        return
    print(text)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text + "\n")


if __name__ == "__main__":
    main()
