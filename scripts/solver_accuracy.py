#!/usr/bin/env python
"""Solver settings on evidence: how far the G1's trajectory under a few ``iterations`` / ``ls_iterations`` settings
drifts from a converged solve (100 / 50), with random PD targets and floor contacts (C MuJoCo, same Newton
solver as MJWarp), and how often each setting ends a step at its iteration limit. Writes JSON.

    python scripts/solver_accuracy.py --out docs/benchmarks/solver_accuracy.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mujoco
import numpy as np


def rollout(model: mujoco.MjModel, iterations: int, ls_iterations: int, targets: np.ndarray, q0: np.ndarray):
    m = mujoco.MjModel.from_xml_string("<mujoco/>") if model is None else model
    m.opt.iterations, m.opt.ls_iterations = iterations, ls_iterations
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    traj, at_limit = [], 0
    for ctrl in targets:  # one control step = 4 physics steps
        d.ctrl[:] = ctrl
        for _ in range(4):
            mujoco.mj_step(m, d)
            at_limit += int(d.solver_niter[0] >= iterations)
        traj.append(d.qpos.copy())
    return np.array(traj), at_limit / (4 * len(targets))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/benchmarks/solver_accuracy.json")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--steps", type=int, default=100, help="control steps (50 Hz) per episode")
    args = ap.parse_args()
    from chip.robot import g1
    from chip.sim import WorldConfig, build_world

    world = build_world(WorldConfig())
    m = world.model
    home = np.zeros(m.nq)
    home[0:3], home[3:7] = g1.STAND_ROOT_POS, g1.STAND_ROOT_QUAT
    home[world.robot_joint_qpos_adr] = g1.DEFAULT_JOINT_POS
    rng = np.random.default_rng(0)
    settings = [(100, 50), (20, 20), (10, 20), (5, 10), (3, 5)]
    rows = {s: {"err": [], "limit": []} for s in settings}
    for _ in range(args.episodes):
        targets = g1.DEFAULT_JOINT_POS + 0.3 * rng.standard_normal((args.steps, g1.NUM_JOINTS)) * g1.EFFORT_RANGE
        ref = None
        for s in settings:
            traj, limit = rollout(m, *s, targets, home)
            ref = traj if ref is None else ref
            rows[s]["err"].append(float(np.abs(traj[:, :3] - ref[:, :3]).max()))
            rows[s]["limit"].append(limit)
    out = {
        "model": "CHIP G1 + floor (C MuJoCo, pyramidal cone, dt 0.005)",
        "episodes": args.episodes,
        "control_steps": args.steps,
        "reference": "iterations 100, ls_iterations 50",
        "results": [
            {
                "iterations": s[0],
                "ls_iterations": s[1],
                "max_root_pos_drift_m": max(r["err"]),
                "mean_root_pos_drift_m": float(np.mean(r["err"])),
                "fraction_of_steps_at_iteration_limit": float(np.mean(r["limit"])),
            }
            for s, r in rows.items()
        ],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out["results"], indent=1))


if __name__ == "__main__":
    main()
