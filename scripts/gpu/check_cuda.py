#!/usr/bin/env python
"""GPU correctness check, run first on a fresh host (exits 1 on any mismatch):

1. ``WarpSimulator.step`` graph-captured vs eager on CUDA, and CUDA vs C MuJoCo (robot qpos after 40 physics steps);
2. the env's CUDA graphs vs the same functions run eagerly on the same state (rewards, terminations,
   observations): deterministic, so it must agree to float tolerance (a rollout-level comparison cannot:
   contact sums are reassociated and the divergence grows chaotically through resets);
3. rsl-rl's rollout storage holds, for every transition, the observation the action was computed from;
4. Stage II's env (the prior's ``context`` and ``proprio_history`` groups, which read the warp-cast heightmap):
   the observations ``env.step`` returns (graph replay) vs the refresh run eagerly on the same state.

    python scripts/gpu/check_cuda.py [--device cuda]
"""

from __future__ import annotations

import argparse
import sys
import time

import mujoco
import numpy as np
import torch

from chip.robot import g1
from chip.sim import WarpSimulator, WorldConfig, build_world


def run(sim: WarpSimulator, targets: torch.Tensor, steps: int) -> torch.Tensor:
    sim.reset(None)
    for _ in range(steps):
        sim.ctrl.copy_(targets)
        sim.step()
    return sim.qpos.clone()


def check_sim(dev: str) -> list[str]:
    world = build_world(WorldConfig(objects=("box",), scene_boxes=4))
    n, steps = 64, 10
    gen = torch.Generator(device=dev).manual_seed(0)
    targets = torch.as_tensor(g1.DEFAULT_JOINT_POS, dtype=torch.float32, device=dev) + 0.1 * torch.randn(
        n, 29, generator=gen, device=dev
    )
    graphed = run(WarpSimulator(world, n, device=dev, use_cuda_graph=True), targets, steps)
    eager = run(WarpSimulator(world, n, device=dev, use_cuda_graph=False), targets, steps)
    robot = slice(0, 36)
    d_graph = (graphed[:, robot] - eager[:, robot]).abs().max().item()
    m, d = world.model, mujoco.MjData(world.model)
    sim = WarpSimulator(world, 1, device=dev)
    sim.reset(None)
    d.qpos[:] = sim.qpos[0].double().cpu().numpy()
    d.ctrl[:] = targets[0].double().cpu().numpy()
    for _ in range(steps * sim.decimation):
        mujoco.mj_step(m, d)
    d_c = float(np.abs(graphed[0, robot].double().cpu().numpy() - d.qpos[robot]).max())
    print(f"[sim] max |qpos| graph vs eager: {d_graph:.2e}; {dev} vs C MuJoCo ({steps * 4} physics steps): {d_c:.2e}")
    bad = []
    if not (d_graph < 1e-4 and torch.isfinite(graphed).all().item()):
        bad.append(f"sim graph vs eager {d_graph:.2e}")
    if not d_c < 5e-3:
        bad.append(f"sim vs C MuJoCo {d_c:.2e}")
    return bad


def _max_diff(a, b) -> float:
    if isinstance(a, torch.Tensor):
        return float((a.float() - b.float()).abs().max()) if a.numel() else 0.0
    if isinstance(a, dict):
        return max((_max_diff(a[k], b[k]) for k in a), default=0.0)
    if isinstance(a, (tuple, list)):
        return max((_max_diff(x, y) for x, y in zip(a, b)), default=0.0)
    return 0.0


def check_env(dev: str, num_envs: int = 256, steps: int = 30) -> list[str]:
    from omegaconf import OmegaConf

    from chip.algorithms.ppo import PPOConfig
    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.env import TrackingEnv
    from chip.motion.library import MotionLibrary
    from chip.motion.synthetic import synthetic_clips
    from chip.stages.stage1 import ChipRunner, rsl_rl_config
    from chip.utils.cuda_graph import _clone_tree

    lib = MotionLibrary(
        synthetic_clips(("locomotion", "box_transport"), per_category=4, duration_s=4.0), dev, progress=False
    )
    env = TrackingEnv(TrackingEnvConfig(cuda_graph=True), lib, num_envs=num_envs, device=dev, seed=0)
    gen = torch.Generator(device=dev).manual_seed(1)
    worst = {"post": 0.0, "next": 0.0}
    for _ in range(steps):
        env.step(0.3 * torch.randn(num_envs, env.num_actions, device=dev, generator=gen))
        graphed_post = env._graph_post()
        post = _clone_tree({k: graphed_post[k] for k in ("reward", "terminated", "truncated", "err")})
        eager_post = env._post_step()
        worst["post"] = max(worst["post"], _max_diff(post, {k: eager_post[k] for k in post}))
        _, graphed_obs = env._graph_next()
        graphed_obs = _clone_tree(graphed_obs)
        worst["next"] = max(worst["next"], _max_diff(graphed_obs, env._next_step()[1]))
    print(
        f"[env] graph vs eager on the same state, max |diff| over {steps} steps: reward/terminations/errors "
        f"{worst['post']:.2e}, observations {worst['next']:.2e}"
    )
    bad = [f"env graph vs eager ({k}) {v:.2e}" for k, v in worst.items() if not v < 1e-4]

    # rsl-rl stores the observation each action was computed from
    ppo = OmegaConf.structured(PPOConfig(num_steps_per_env=8))
    runner = ChipRunner(env, rsl_rl_config(ppo, num_envs, 10**9), log_dir=None, device=dev, run_config={})
    alg, seen, act = runner.alg, [], runner.alg.act
    alg.act = lambda o: (seen.append(o.clone()), act(o))[1]
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(8):
            obs, r, d, x = env.step(alg.act(obs))
            alg.process_env_step(obs, r, d, x)
    diff = max(_max_diff(alg.storage.observations[t].to_dict(), s.to_dict()) for t, s in enumerate(seen))
    print(f"[ppo] stored vs acted-on observations, max |diff|: {diff:.2e}")
    if diff != 0.0:
        bad.append(f"rollout storage holds other observations than acted on ({diff:.2e})")
    return bad


def check_prior_env(dev: str, num_envs: int = 64, steps: int = 20) -> list[str]:
    from chip.context import BPS
    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.context import context_schema
    from chip.envs.tracking.env import TrackingEnv
    from chip.motion.library import MotionLibrary
    from chip.motion.synthetic import synthetic_clips

    lib = MotionLibrary(
        synthetic_clips(("locomotion", "trashcan"), per_category=4, duration_s=4.0), dev, progress=False
    )
    env = TrackingEnv(
        TrackingEnvConfig(cuda_graph=True),
        lib,
        num_envs=num_envs,
        device=dev,
        seed=0,
        context=(context_schema(lib), BPS().to(dev), 2.0),
        history=5,
    )
    gen = torch.Generator(device=dev).manual_seed(2)
    worst = {"context": 0.0, "proprio_history": 0.0}
    for _ in range(steps):
        obs = env.step(0.3 * torch.randn(num_envs, env.num_actions, device=dev, generator=gen))[0]
        eager = env._next_step()[1]  # the same refresh, eagerly (its heightmap cast on the spot)
        for g in worst:
            worst[g] = max(worst[g], _max_diff(obs[g], eager[g]))
    print(
        f"[prior env] step() vs eager refresh, max |diff| over {steps} steps: context {worst['context']:.2e}, "
        f"proprio_history {worst['proprio_history']:.2e}"
    )
    return [f"prior env graph vs eager ({k}) {v:.2e}" for k, v in worst.items() if not v < 1e-4]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    dev = ap.parse_args().device
    t0 = time.time()
    bad = check_sim(dev)
    print(f"[check] sim done in {time.time() - t0:.0f} s (includes kernel compilation on a fresh host)")
    bad += check_env(dev)
    bad += check_prior_env(dev)
    print(f"[check] {'OK' if not bad else 'MISMATCH: ' + '; '.join(bad)} ({time.time() - t0:.0f} s)")
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
