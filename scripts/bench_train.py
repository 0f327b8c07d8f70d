#!/usr/bin/env python
"""Stage-I training throughput: env steps/s of PPO (collection + learning) and of the raw physics, as JSON.

    python scripts/bench_train.py --device cuda --num-envs 4096 --iterations 20 [--expert trashcan]
        [--corpus data/corpus] [--output docs/benchmarks/stage1_train.json]

Without ``--corpus`` a synthetic corpus (standing/walking clips of the expert's categories) is used, so it
runs on a bare GPU host. Warm-up iterations (kernel compilation, CUDA-graph capture) are excluded. Correctness
of the env's CUDA graphs is checked by ``scripts/gpu/check_cuda.py`` (graph vs eager on the same state), not
here: two rollouts diverge chaotically through resets, so their difference cannot tell a bug from float noise.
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--expert", default="trashcan")
    p.add_argument("--corpus", default=None)
    p.add_argument("--output", default=None, help="JSON file (default: print only)")
    args = p.parse_args()

    from omegaconf import OmegaConf

    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.env import TrackingEnv
    from chip.envs.tracking.experts import expert_categories
    from chip.motion.library import MotionLibrary
    from chip.stages.stage1 import ChipRunner, load_library, resolve_device, rsl_rl_config
    from chip.utils.config import PPOConfig
    from chip.utils.synthetic_corpus import synthetic_clips

    device = resolve_device(args.device)
    if args.corpus:
        lib = load_library(args.corpus, args.expert, device)
    else:
        lib = MotionLibrary(synthetic_clips(expert_categories(args.expert), per_category=8, duration_s=10.0),
                            device, progress=False)  # fmt: skip
    env = TrackingEnv(TrackingEnvConfig(), lib, num_envs=args.num_envs, device=device)
    ppo = OmegaConf.structured(PPOConfig)
    train_cfg = rsl_rl_config(ppo, args.num_envs, save_interval=10**9)
    runner = ChipRunner(env, train_cfg, log_dir=None, device=device, run_config={})
    horizon = train_cfg["num_steps_per_env"]

    runner.learn(args.warmup)
    _sync(device)
    t0 = time.perf_counter()
    runner.learn(args.iterations)
    _sync(device)
    train_s = time.perf_counter() - t0
    train_sps = args.iterations * horizon * args.num_envs / train_s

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

    name = torch.cuda.get_device_name(0) if device.startswith("cuda") else "cpu"
    result = {
        "device": name,
        "date": datetime.date.today().isoformat(),
        "expert": args.expert,
        "corpus": args.corpus or "synthetic",
        "num_envs": args.num_envs,
        "iterations": args.iterations,
        "horizon": horizon,
        "train_env_steps_per_s": round(train_sps),
        "collect_env_steps_per_s": round(collect_sps),
        "raw_physics_control_steps_per_s": round(physics_sps),
        "train_vs_raw_physics": round(train_sps / physics_sps, 3),
        "failure_counts": sim.failure_counts,
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text + "\n")


if __name__ == "__main__":
    main()
