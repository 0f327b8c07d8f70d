#!/usr/bin/env python
"""Sim-layer throughput: CHIP's full control step per backend vs the bare physics of the same model.

On ``--device cuda``: the warp backend vs raw graph-captured ``mjw.step``. On ``--device cpu``: both backends
side by side, C MuJoCo (``MujocoSimulator``) and MuJoCo-Warp on warp's CPU device, each against the ceiling
of raw ``mujoco.rollout`` (C MuJoCo, ``nthread`` = available cores, one call per control step), plus a
measurement of the per-world furniture-size mechanisms (expanded model fields vs per-world model copies).

Writes ``{"device", "cpu", "date", "results": [{backend, num_worlds, heightmap, contacts,
raw_physics_steps_per_s, env_physics_steps_per_s, ratio, ...}], "furniture_mechanism": [...]}``
(default ``docs/benchmarks/sim.json``, or ``docs/benchmarks/cpu_backend_sim.json`` on the CPU).

    python scripts/bench_sim.py --device cuda --worlds 1024 4096 8192
    python scripts/bench_sim.py --device cpu --worlds 64 256
"""

from __future__ import annotations

import argparse
import copy
import datetime
import json
import os
import subprocess
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

from chip.robot import g1
from chip.sim import MujocoSimulator, WarpSimulator, WorldConfig, build_world
from chip.sim.mujoco_backend import available_cpus

CONFIGS = (("none", False), ("none", True), ("rays", True), ("closed_form", True))  # (heightmap, contacts)


def cpu_model() -> str:
    """lscpu's model name and core count, e.g. 'Intel(R) Xeon(R) Processor, 2 CPUs'."""
    try:
        info = dict(
            line.split(":", 1)
            for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
            if ":" in line
        )
        return f"{info.get('Model name', '?').strip()}, {info.get('CPU(s)', '?').strip()} CPUs"
    except OSError:
        return "unknown"


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        import warp as wp

        wp.synchronize_device(device)
        torch.cuda.synchronize()


def _targets(num_worlds: int, device: str, seed: int) -> torch.Tensor:
    gen = torch.Generator(device=device).manual_seed(seed)
    base = torch.as_tensor(g1.DEFAULT_JOINT_POS, dtype=torch.float32, device=device)
    return base + 0.3 * torch.randn(num_worlds, 29, generator=gen, device=device)


def bench_raw_warp(sim: WarpSimulator, steps: int, seed: int) -> float:
    """Physics steps/s of bare ``mjw.step`` x decimation (graph-captured on CUDA), same model and buffers."""
    import mujoco_warp as mjw
    import warp as wp

    sim.reset(None)
    sim.ctrl.copy_(_targets(sim.num_worlds, sim.device, seed))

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


def bench_raw_rollout(sim: MujocoSimulator, steps: int, seed: int) -> float:
    """Physics steps/s of bare ``mujoco.rollout`` on the sim's model from its home state, fresh controls
    each control step (one call of ``decimation`` substeps), ``sim.nthread`` threads."""
    from mujoco import rollout

    m, n = sim.world.model, sim.num_worlds
    d = mujoco.MjData(m)
    d.qpos[:] = sim._home_qpos_np
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros((n, mujoco.mj_stateSize(m, spec)))
    mujoco.mj_getState(m, d, state[0], spec)
    state[:] = state[0]
    ctrl = np.repeat(_targets(n, "cpu", seed).double().numpy()[:, None], sim.decimation, 1)  # (N, dec, nu)
    datas = [mujoco.MjData(m) for _ in range(sim.nthread)]
    with rollout.Rollout(nthread=sim.nthread) as r:
        out, _ = r.rollout(m, datas, state, ctrl)  # warm-up
        t0 = time.perf_counter()
        for _ in range(steps):
            out, _ = r.rollout(m, datas, state, ctrl)
            state = out[:, -1]
    return steps * sim.decimation * n / (time.perf_counter() - t0)


def bench_env(sim, steps: int, seed: int) -> float:
    """Physics steps/s of ``sim.step`` (contacts, failure checks, optional heightmap) with the action written
    every control step, as an environment does."""
    sim.reset(None)
    targets = _targets(sim.num_worlds, sim.device, seed)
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


def bench_furniture_mechanism(world, n: int, steps: int, nthread: int) -> list[dict]:
    """Raw ``Batch.step`` physics steps/s: one shared model, furniture sizes as expanded per-world fields (what
    ``MujocoSimulator`` uses), and one ``MjModel`` copy per world (``set_models``)."""
    from mujoco.batch import Batch

    rows = []
    for mechanism in ("shared_model", "expanded_fields", "model_copies"):
        b = Batch(world.model, n, nthread=nthread)
        if mechanism == "expanded_fields":
            for k in ("geom_size", "geom_rbound", "geom_aabb", "bvh_aabb"):
                b.expand(k)
        elif mechanism == "model_copies":
            b.set_models([copy.copy(world.model) for _ in range(n)])
        b.qpos[:, 0:3], b.qpos[:, 3:7] = g1.STAND_ROOT_POS, g1.STAND_ROOT_QUAT
        b.qpos[:, world.robot_joint_qpos_adr] = g1.DEFAULT_JOINT_POS
        b.ctrl[:] = _targets(n, "cpu", 0).double().numpy()
        b.step(nstep=4)
        t0 = time.perf_counter()
        for _ in range(steps):
            b.step(nstep=4)
        rows.append(
            {
                "mechanism": mechanism,
                "num_worlds": n,
                "physics_steps_per_s": 4 * steps * n / (time.perf_counter() - t0),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, nargs="+", default=None, help="default 1024 4096 8192 (cuda), 64 256 (cpu)")
    ap.add_argument("--steps", type=int, default=200, help="control steps timed per measurement")
    ap.add_argument("--warp-steps", type=int, default=40, help="control steps per warp measurement on the CPU (slow)")
    ap.add_argument("--backends", nargs="+", default=["mujoco", "warp"], help="on the CPU")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    cpu = args.device == "cpu"
    worlds = args.worlds or ([64, 256] if cpu else [1024, 4096, 8192])
    out_path = Path(args.out or ("docs/benchmarks/cpu_backend_sim.json" if cpu else "docs/benchmarks/sim.json"))
    world = build_world(WorldConfig(scene_boxes=8))  # furniture slots, so both heightmap paths have boxes to see
    device = "cpu" if cpu else torch.cuda.get_device_name()
    out = {
        "device": device,
        "cpu": cpu_model(),
        "threads": available_cpus(),
        "date": datetime.date.today().isoformat(),
        "command": "python scripts/bench_sim.py "
        + " ".join(
            f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
            for k, v in vars(args).items()
            if v is not None
        ),
        "load_average_at_start": os.getloadavg(),
        "results": [],
        "furniture_mechanism": [],
    }
    out_path.parent.mkdir(parents=True, exist_ok=True)

    def record(row: dict) -> None:
        print(json.dumps(row), flush=True)
        out["results"].append(row)
        out["load_average_now"] = os.getloadavg()  # other processes on the cores skew every figure
        out_path.write_text(json.dumps(out, indent=2) + "\n")  # after every row: a cut-short run keeps its rows

    for n in worlds:
        ceiling = None
        if cpu and "mujoco" in args.backends:
            for heightmap, contacts in CONFIGS:
                sim = MujocoSimulator(
                    world,
                    n,
                    heightmap_in_step=heightmap != "none",
                    heightmap_objects=heightmap == "rays",
                    track_contacts=contacts,
                )
                ceiling = ceiling or bench_raw_rollout(sim, args.steps, seed=0)
                env = bench_env(sim, args.steps, seed=0)
                record(
                    dict(
                        backend="mujoco",
                        num_worlds=n,
                        heightmap=heightmap,
                        contacts=contacts,
                        raw="mujoco.rollout",
                        raw_physics_steps_per_s=ceiling,
                        env_physics_steps_per_s=env,
                        ratio=env / ceiling,
                    )
                )
            out["furniture_mechanism"] += bench_furniture_mechanism(world, n, args.steps, available_cpus())
            out_path.write_text(json.dumps(out, indent=2) + "\n")
        if not cpu or "warp" in args.backends:
            steps = args.warp_steps if cpu else args.steps
            for heightmap, contacts in CONFIGS:
                sim = WarpSimulator(
                    world,
                    num_worlds=n,
                    device=args.device,
                    heightmap_in_step=heightmap != "none",
                    heightmap_objects=heightmap == "rays",
                    track_contacts=contacts,
                )
                raw = bench_raw_warp(sim, steps, seed=0)
                env = bench_env(sim, steps, seed=0)
                row = dict(
                    backend="warp",
                    num_worlds=n,
                    heightmap=heightmap,
                    contacts=contacts,
                    raw="mjw.step",
                    raw_physics_steps_per_s=raw,
                    env_physics_steps_per_s=env,
                    ratio=env / raw,
                )
                if cpu and ceiling:
                    row["ratio_to_mujoco_rollout"] = env / ceiling
                record(row)
                del sim
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
