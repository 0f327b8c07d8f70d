#!/usr/bin/env python
"""GPU correctness smoke check: graph-captured vs eager ``Simulator.step`` on CUDA, and CUDA vs C MuJoCo.

    python scripts/gpu/check_cuda.py [--device cuda]    # exits non-zero on a mismatch
"""

from __future__ import annotations

import argparse
import sys

import mujoco
import numpy as np
import torch

from chip.robot import g1
from chip.sim import Simulator, WorldConfig, build_world


def run(sim: Simulator, targets: torch.Tensor, steps: int) -> torch.Tensor:
    sim.reset(None)
    for _ in range(steps):
        sim.ctrl.copy_(targets)
        sim.step()
    return sim.qpos.clone()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="cuda")
    dev = ap.parse_args().device
    world = build_world(WorldConfig(objects=("box",), scene_boxes=4))
    n, steps = 64, 10
    gen = torch.Generator(device=dev).manual_seed(0)
    targets = torch.as_tensor(g1.DEFAULT_JOINT_POS, dtype=torch.float32, device=dev) + 0.1 * torch.randn(
        n, 29, generator=gen, device=dev
    )
    graphed = run(Simulator(world, n, device=dev, use_cuda_graph=True), targets, steps)
    eager = run(Simulator(world, n, device=dev, use_cuda_graph=False), targets, steps)
    robot = slice(0, 36)
    d_graph = (graphed[:, robot] - eager[:, robot]).abs().max().item()
    m, d = world.model, mujoco.MjData(world.model)
    sim = Simulator(world, 1, device=dev)
    sim.reset(None)
    d.qpos[:] = sim.qpos[0].double().cpu().numpy()
    d.ctrl[:] = targets[0].double().cpu().numpy()
    for _ in range(steps * sim.decimation):
        mujoco.mj_step(m, d)
    d_c = float(np.abs(graphed[0, robot].double().cpu().numpy() - d.qpos[robot]).max())
    print(f"max |qpos| graph vs eager: {d_graph:.2e}; {dev} vs C MuJoCo (world 0, {steps * 4} physics steps): {d_c:.2e}")
    ok = d_graph < 1e-4 and d_c < 5e-3 and torch.isfinite(graphed).all().item()
    print("OK" if ok else "MISMATCH")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
