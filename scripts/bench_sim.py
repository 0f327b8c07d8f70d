#!/usr/bin/env python
"""Sim-layer throughput: raw graph-captured ``mjw.step`` vs CHIP's full control step, same model.

Writes ``{"device", "date", "results": [{num_worlds, heightmap, contacts, raw_physics_steps_per_s,
env_physics_steps_per_s, ratio}, ...]}`` (default ``docs/benchmarks/sim.json``).

    python scripts/bench_sim.py --device cuda --worlds 1024 4096 8192
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path

import mujoco_warp as mjw
import torch
import warp as wp

from chip.robot import g1
from chip.sim import Simulator, WorldConfig, build_world


def _sync(device: str) -> None:
    wp.synchronize_device(device)
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _targets(sim: Simulator, gen: torch.Generator) -> torch.Tensor:
    base = torch.as_tensor(g1.DEFAULT_JOINT_POS, dtype=torch.float32, device=sim.device)
    noise = torch.randn(sim.num_worlds, 29, generator=gen, device=sim.device)
    return base + 0.3 * noise


def bench_raw(sim: Simulator, steps: int, seed: int) -> float:
    """Physics steps/s of bare ``mjw.step`` x decimation, graph-captured, same model and buffers."""
    gen = torch.Generator(device=sim.device).manual_seed(seed)
    sim.reset(None)
    sim.ctrl.copy_(_targets(sim, gen))

    def physics():
        for _ in range(sim.decimation):
            mjw.step(sim.m, sim.d)

    with wp.ScopedDevice(sim.device):
        physics()
        graph = None
        if sim.device.startswith("cuda"):
            with wp.ScopedCapture() as cap:
                physics()
            graph = cap.graph
        _sync(sim.device)
        t0 = time.perf_counter()
        for _ in range(steps):
            wp.capture_launch(graph) if graph is not None else physics()
        _sync(sim.device)
    return steps * sim.decimation * sim.num_worlds / (time.perf_counter() - t0)


def bench_env(sim: Simulator, steps: int, seed: int) -> float:
    """Physics steps/s of ``Simulator.step`` (contacts, failure checks, optional heightmap) with a fresh
    action written every control step, as an environment does."""
    gen = torch.Generator(device=sim.device).manual_seed(seed)
    sim.reset(None)
    targets = _targets(sim, gen)
    for _ in range(3):  # warm-up and graph capture
        sim.ctrl.copy_(targets)
        sim.step()
    _sync(sim.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.ctrl.copy_(targets)
        sim.step()
    _sync(sim.device)
    return steps * sim.decimation * sim.num_worlds / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 8192])
    ap.add_argument("--steps", type=int, default=200, help="control steps timed per measurement")
    ap.add_argument("--out", default="docs/benchmarks/sim.json")
    args = ap.parse_args()
    world = build_world(WorldConfig(scene_boxes=8))  # furniture slots, so both heightmap paths have boxes to see
    device = torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu (warp)"
    out = {"device": device, "date": datetime.date.today().isoformat(), "results": []}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    for n in args.worlds:
        for heightmap, contacts in (("none", False), ("none", True), ("rays", True), ("closed_form", True)):
            sim = Simulator(world, num_worlds=n, device=args.device, heightmap_in_step=heightmap != "none",
                            heightmap_objects=heightmap == "rays", track_contacts=contacts)  # fmt: skip
            raw = bench_raw(sim, args.steps, seed=0)
            env = bench_env(sim, args.steps, seed=0)
            row = dict(num_worlds=n, heightmap=heightmap, contacts=contacts, raw_physics_steps_per_s=raw,
                       env_physics_steps_per_s=env, ratio=env / raw)  # fmt: skip
            print(json.dumps(row), flush=True)
            out["results"].append(row)
            Path(args.out).write_text(json.dumps(out, indent=2) + "\n")  # after every row: a cut-short run keeps its rows
            del sim
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
