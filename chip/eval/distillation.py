"""Stage-II evaluation loops (``scripts/eval.py stage=2``; the wiring is ``chip.stages.stage2.evaluate``).

summarize          success, fall rate, frame-weighted MPJPE and anchor error of ``evaluate_tracking`` episodes
per_category       the same per motion category of the episodes' clips
student_vs_teacher the student's success as a fraction of the teacher's, its MPJPE as a multiple (goal ≥ 0.9, ≤ 1.2)
prior_accuracy     top-1/top-5 of the prior against the student's tokens on states the student visits
prior_alone        the prior acting without a reference (a ``SkillTokenPolicy`` with the prior as its head)

The rollouts read the env's ``proprio_history`` and ``context`` observation groups (a ``TrackingEnv`` built with
``context=`` and ``history=``, ``chip.envs.tracking.context``), as Stage II's training loop does.
"""

from __future__ import annotations

import torch

from chip.context.observe import GOAL_HUMAN, GOAL_OBJECT
from chip.eval.prior import code_accuracy
from chip.motion.categories import CATEGORY_TABLE
from chip.policies.skill import student_input


# ------------------------------------------------------------------------------------------- tracking tables
def summarize(episodes: list[dict]) -> dict:
    """Success, fall rate, frame-weighted MPJPE and anchor error of ``episodes`` (``evaluate_tracking`` rows)."""
    n, steps = max(len(episodes), 1), max(sum(e["steps"] for e in episodes), 1)
    fw = lambda k: sum(e[k] * e["steps"] for e in episodes) / steps  # noqa: E731
    return {
        "num_episodes": len(episodes),
        "success_rate": sum(e["success"] for e in episodes) / n,
        "fall_rate": sum(e["fell"] for e in episodes) / n,
        "mpjpe_m": fw("mpjpe_m"),
        "anchor_error_m": fw("anchor_error_m"),
    }


def per_category(report: dict, lib) -> dict[str, dict]:
    """{category: ``summarize``} of the episodes of ``report`` grouped by their clip's category in ``lib``."""
    cat_of = {name: CATEGORY_TABLE[int(c)].name for name, c in zip(lib.clip_names, lib.clip_category.tolist())}
    groups: dict[str, list] = {}
    for e in report["episodes"]:
        groups.setdefault(cat_of[e["clip"]], []).append(e)
    return {c: summarize(eps) for c, eps in sorted(groups.items())}


def student_vs_teacher(tracking: dict, min_success_ratio: float = 0.9, max_mpjpe_ratio: float = 1.2) -> dict:
    """Per category (and 'all'): the student's success as a fraction of the teacher's and its MPJPE as a multiple
    of the teacher's, with the issue's goal (≥ 0.9 and ≤ 1.2) checked; a teacher at 0 % success gives ratio None."""
    out = {}
    for cat, t in tracking["teacher"].items():
        s = tracking["student"][cat]
        success = s["success_rate"] / t["success_rate"] if t["success_rate"] > 0 else None
        mpjpe = s["mpjpe_m"] / t["mpjpe_m"] if t["mpjpe_m"] > 0 else None
        out[cat] = {
            "success_ratio": success,
            "mpjpe_ratio": mpjpe,
            "meets_goal": success is not None
            and mpjpe is not None
            and success >= min_success_ratio - 1e-9
            and mpjpe <= max_mpjpe_ratio + 1e-9,
        }
    return out


# ------------------------------------------------------------------------------------------- prior
@torch.inference_mode()
def prior_accuracy(env, policy, steps: int, clip_ids: torch.Tensor | None = None) -> dict[str, float]:
    """Top-1/top-5 of the prior (``policy.head`` of a ``SkillTokenPolicy``) against the student's tokens
    (``policy.student``) on states the student visits, from the starts of ``clip_ids`` (indices into ``env.lib``,
    cycled over the envs; default every clip)."""
    n, dev, student = env.num_envs, env.device, policy.student
    clip_ids = torch.arange(env.lib.num_clips, device=dev) if clip_ids is None else clip_ids.to(dev)
    obs = env.reset_to(
        torch.arange(n, device=dev),
        clip_ids[torch.arange(n, device=dev) % clip_ids.numel()],
        torch.zeros(n, device=dev),
    )
    rows = {"hist": [], "avail": [], "codes": [], "ctx": []}
    for _ in range(steps):
        o_e = student_input(obs)
        hist, ctx, avail = policy.inputs(obs)
        rows["hist"].append(hist)
        rows["avail"].append(avail)
        rows["ctx"].append(ctx)
        rows["codes"].append(student.codes(o_e))
        obs = env.step(student(o_e, obs["proprio"])[0])[0]
    ctx = {k: torch.cat([c[k] for c in rows["ctx"]]) for k in rows["ctx"][0]}
    return code_accuracy(policy.head, torch.cat(rows["hist"]), ctx, torch.cat(rows["avail"]), torch.cat(rows["codes"]))


@torch.inference_mode()
def prior_alone(env, policy, horizon_s: float, fall_height: float, seed: int) -> dict:
    """The prior acting without a reference: ``policy`` (a ``SkillTokenPolicy`` whose head is the prior; its
    ``temperature``) on the env's observation groups. The env keeps only the bad-world termination; an env's
    rollout ends at its first done (clip end) or the horizon; fell = pelvis below ``fall_height`` (or a failed
    world). Goal distances: ``env.command.context.goal_distance()`` at each env's last step alive."""
    n, dev, context = env.num_envs, env.device, env.command.context
    gen = torch.Generator(device=dev).manual_seed(seed)
    obs = env.reset_to(
        torch.arange(n, device=dev), torch.arange(n, device=dev) % env.lib.num_clips, torch.zeros(n, device=dev)
    )
    alive = torch.ones(n, dtype=torch.bool, device=dev)
    fell, steps = torch.zeros_like(alive), torch.zeros(n, device=dev)
    goal_dist = torch.full((n,), float("nan"), device=dev)  # at each env's last alive step
    kind = context.goal_kind.clone()  # the goal of each env's clip (the envs restart only when their rollout ended)
    for _ in range(max(1, int(horizon_s / env.dt))):
        goal_dist = torch.where(alive, context.goal_distance(), goal_dist)
        obs, _, dones, _ = env.step(policy.act(obs, gen))
        fell |= alive & ((env.sim.body_pos_w[:, 0, 2] < fall_height) | env.last_terminated)
        steps += alive.float()
        alive &= ~(dones | fell)
        if not bool(alive.any()):
            break
    by_kind = {name: goal_dist[(kind == k) & ~fell] for name, k in (("human", GOAL_HUMAN), ("object", GOAL_OBJECT))}
    return {
        "num_envs": n,
        "horizon_s": horizon_s,
        "temperature": policy.temperature,
        "fall_height_m": fall_height,
        "fall_rate": float(fell.float().mean()),
        "mean_steps": float(steps.mean()),
        # distance to the goal token's target where the rollout ended, envs that did not fall
        **{f"goal_distance_{k}_m": float(d.mean()) if d.numel() else None for k, d in by_kind.items()},
        **{f"goal_envs_{k}": int(d.numel()) for k, d in by_kind.items()},
    }
