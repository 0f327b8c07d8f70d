#!/usr/bin/env python
"""Sim-to-sim check: re-evaluate every committed Stage-I expert on the CPU (C MuJoCo, float64) and compare, clip
for clip, with the GPU (MuJoCo-Warp) evaluation JSON committed beside it:

    python scripts/sim2sim.py [checkpoints=checkpoints] [clips=N] [horizon_s=S] [corpus=PATH] [out_dir=runs/sim2sim]

``checkpoints/<expert>/policy.pt`` + ``checkpoints/<expert>/eval.json`` (``episodes``: one record per clip).
``clips=N``: only the expert's first N clips (library order); ``horizon_s``: default the GPU eval's. An expert
passes when (tolerances ``TOLERANCES``, chosen from the measurement in docs/ecosystem.md):
  outcome     ≥ 90 % of the compared clips have the same outcome (success / early termination)
  per clip    |ΔMPJPE| ≤ 5 mm on every clip both simulators tracked to its end
  aggregate   |Δ mean MPJPE| ≤ 5 mm over the compared clips
A GPU episode longer than the CPU horizon is compared by its outcome only (did it survive to the horizon).
Clips on one side only are listed, not compared. Prints one table; exit 1 if any expert fails.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIELDS = {
    "checkpoints": "checkpoints",
    "clips": "0",
    "horizon_s": "",
    "corpus": "",
    "out_dir": "runs/sim2sim",
    "num_envs": "64",
}


@dataclass(frozen=True)
class Tolerances:
    min_outcome_agreement: float = 0.9  # fraction of compared clips with the same success / failure
    max_clip_mpjpe_diff_m: float = 0.005  # per clip, on clips both tracked to the end
    max_mean_mpjpe_diff_m: float = 0.005  # mean over the compared clips


TOLERANCES = Tolerances()
CONTROL_DT_S = 0.02  # 50 Hz; CPU reports carry their env's dt_s


def gpu_outcome_at(record: dict, horizon_steps: int | None) -> tuple[bool, bool]:
    """(success, complete) of a GPU episode record seen through a shorter CPU horizon of ``horizon_steps``
    control steps (None: the same horizon). Success: it survived to that horizon. Complete: it ended (clip end
    or early termination) within it, so the CPU episode covers the same steps and its MPJPE is comparable."""
    if horizon_steps is None:
        return bool(record["success"]), True
    return bool(record["success"]) or record["steps"] >= horizon_steps, record["steps"] < horizon_steps


def compare_reports(gpu: dict, cpu: dict, tol: Tolerances = TOLERANCES) -> dict:
    """Clip-for-clip comparison of two ``chip.eval.tracking`` reports (the CPU one may be shorter or truncated)."""
    horizon_steps = None
    if cpu["horizon_s"] < gpu["horizon_s"] - 1e-9:
        horizon_steps = int(math.floor(cpu["horizon_s"] / cpu.get("dt_s", CONTROL_DT_S) + 1e-6))
    gpu_by_clip = {e["clip"]: e for e in gpu["episodes"]}
    rows, cpu_only = [], []
    for c in cpu["episodes"]:
        g = gpu_by_clip.get(c["clip"])
        if g is None:
            cpu_only.append(c["clip"])
            continue
        g_success, complete = gpu_outcome_at(g, horizon_steps)
        both_tracked = complete and g_success and c["success"]
        rows.append(
            {
                "clip": c["clip"],
                "gpu_success": g_success,
                "cpu_success": bool(c["success"]),
                "gpu_steps": g["steps"],
                "cpu_steps": c["steps"],
                "gpu_mpjpe_m": g["mpjpe_m"] if complete else None,
                "cpu_mpjpe_m": c["mpjpe_m"],
                "complete": complete,
                "mpjpe_diff_m": abs(g["mpjpe_m"] - c["mpjpe_m"]) if both_tracked else None,
            }
        )
    n = len(rows)
    agree = sum(r["gpu_success"] == r["cpu_success"] for r in rows)
    diffs = [r["mpjpe_diff_m"] for r in rows if r["mpjpe_diff_m"] is not None]
    complete = [r for r in rows if r["complete"]]
    mean = lambda xs: sum(xs) / len(xs) if xs else float("nan")  # noqa: E731
    mean_diff = (
        abs(mean([r["gpu_mpjpe_m"] for r in complete]) - mean([r["cpu_mpjpe_m"] for r in complete]))
        if complete
        else 0.0
    )
    failures = []
    if n == 0:
        failures.append("no clip in common")
    if n and agree / n < tol.min_outcome_agreement:
        failures.append(f"outcome agreement {agree}/{n} < {tol.min_outcome_agreement:.0%}")
    worst = max(diffs, default=0.0)
    if worst > tol.max_clip_mpjpe_diff_m:
        bad = [r["clip"] for r in rows if (r["mpjpe_diff_m"] or 0.0) > tol.max_clip_mpjpe_diff_m]
        failures.append(
            f"per-clip |ΔMPJPE| {worst * 1000:.1f} mm > {tol.max_clip_mpjpe_diff_m * 1000:g} mm ({', '.join(bad[:5])})"
        )
    if not math.isfinite(mean_diff) or mean_diff > tol.max_mean_mpjpe_diff_m:
        failures.append(f"mean |ΔMPJPE| {mean_diff * 1000:.1f} mm > {tol.max_mean_mpjpe_diff_m * 1000:g} mm")
    return {
        "clips_compared": n,
        "outcome_agreement": agree,
        "clips_cpu_only": cpu_only,
        "clips_gpu_only": sorted(set(gpu_by_clip) - {c["clip"] for c in cpu["episodes"]}),
        "gpu_success_rate": mean([float(r["gpu_success"]) for r in rows]),
        "cpu_success_rate": mean([float(r["cpu_success"]) for r in rows]),
        "gpu_mean_mpjpe_m": mean([r["gpu_mpjpe_m"] for r in complete]),
        "cpu_mean_mpjpe_m": mean([r["cpu_mpjpe_m"] for r in complete]),
        "max_clip_mpjpe_diff_m": worst,
        "mean_mpjpe_diff_m": mean_diff,
        "passed": not failures,
        "failures": failures,
        "rows": rows,
    }


def cpu_reevaluate(checkpoint: Path, corpus: str | None, clips: int, horizon_s: float, num_envs: int = 64) -> dict:
    """``chip.eval.tracking`` report of ``checkpoint`` on the CPU with the C MuJoCo backend (first ``clips`` clips;
    0 = all), the env configured as saved in the checkpoint."""
    from omegaconf import OmegaConf

    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.env import TrackingEnv
    from chip.eval.tracking import evaluate_tracking
    from chip.policies import Policy
    from chip.stages.stage1 import load_library, schema_mismatch
    from chip.utils.checkpoint import CheckpointError, load_checkpoint
    from chip.utils.kinds import STAGE1_KIND as CHECKPOINT_KIND

    ckpt = load_checkpoint(checkpoint, CHECKPOINT_KIND)
    saved = ckpt["config"]
    expert = saved.get("expert")
    lib = load_library(corpus or saved.get("corpus"), expert, "cpu")
    env_cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrackingEnvConfig), saved["env"]))
    env_cfg.sim_backend, env_cfg.cuda_graph = "mujoco", False
    env_cfg.episode_length_s = horizon_s + 1.0  # the evaluation ends episodes itself
    episodes = min(clips, lib.num_clips) if clips else lib.num_clips
    env = TrackingEnv(env_cfg, lib, num_envs=min(num_envs, episodes), device="cpu", seed=0)
    if (why := schema_mismatch(ckpt.get("obs_schema"), env.obs_schema)) is not None:
        raise CheckpointError(f"checkpoint {checkpoint}: observation schema does not match this env: {why}")
    from chip.sim.mujoco_backend import MujocoSimulator

    if not isinstance(env.sim, MujocoSimulator):
        raise RuntimeError(f"sim2sim: expected the C MuJoCo backend, got {type(env.sim).__name__}")
    report = evaluate_tracking(env, Policy.from_checkpoint(checkpoint, "cpu"), episodes, horizon_s)
    return {
        **report,
        "expert": expert,
        "checkpoint": str(checkpoint),
        "iteration": ckpt["iteration"],
        "corpus": str(corpus or saved.get("corpus")),
        "device": "cpu",
        "sim_backend": type(env.sim).__name__,
        "dt_s": env.dt,
    }


def committed_experts(root: Path) -> list[tuple[str, Path, Path]]:
    """(expert dir name, policy.pt, eval.json) of every ``root/<name>/`` holding both, sorted by name."""
    if not root.is_dir():
        raise FileNotFoundError(f"checkpoints directory {root} not found")
    found = [
        (d.name, d / "policy.pt", d / "eval.json")
        for d in sorted(root.iterdir())
        if (d / "policy.pt").is_file() and (d / "eval.json").is_file()
    ]
    if not found:
        raise FileNotFoundError(f"{root}: no <expert>/policy.pt with an eval.json beside it")
    return found


def format_table(results: dict[str, dict], tol: Tolerances = TOLERANCES) -> str:
    """One table, one row per expert, then the reasons of the failing ones."""
    head = (
        f"{'expert':<12} {'clips':>5} {'agree':>7} {'success gpu/cpu':>16} {'MPJPE gpu/cpu [m]':>18} "
        f"{'max|Δ| clip':>11} {'|Δ| mean':>9}  result"
    )
    lines = [head, "-" * len(head)]
    for name, r in results.items():
        lines.append(
            f"{name:<12} {r['clips_compared']:>5} {r['outcome_agreement']:>3}/{r['clips_compared']:<3} "
            f"{100 * r['gpu_success_rate']:>6.1f}/{100 * r['cpu_success_rate']:<5.1f} %  "
            f"{r['gpu_mean_mpjpe_m']:>8.4f}/{r['cpu_mean_mpjpe_m']:<8.4f} {r['max_clip_mpjpe_diff_m'] * 1000:>8.1f} mm "
            f"{r['mean_mpjpe_diff_m'] * 1000:>6.1f} mm  {'ok' if r['passed'] else 'FAIL'}"
        )
    lines.append(
        f"tolerances: outcome agreement >= {tol.min_outcome_agreement:.0%}, per-clip |ΔMPJPE| <= "
        f"{tol.max_clip_mpjpe_diff_m * 1000:g} mm (clips both tracked to the end), mean |ΔMPJPE| <= "
        f"{tol.max_mean_mpjpe_diff_m * 1000:g} mm"
    )
    for name, r in results.items():
        for f in r["failures"]:
            lines.append(f"FAIL {name}: {f}")
        if r["clips_cpu_only"] or r["clips_gpu_only"]:
            lines.append(
                f"note {name}: not compared (clip on one side only): {len(r['clips_cpu_only'])} CPU-only "
                f"{r['clips_cpu_only'][:3]}..., {len(r['clips_gpu_only'])} GPU-only {r['clips_gpu_only'][:3]}..."
            )
        flips = [x["clip"] for x in r["rows"] if x["gpu_success"] != x["cpu_success"]]
        if flips:
            lines.append(f"note {name}: outcome differs on {flips}")
    if not all(r["passed"] for r in results.values()):
        lines.append(
            "a failure means the simulators disagree or the GPU eval was made on other clips of the same "
            "names (an older corpus: see the eval notes in checkpoints/MANIFEST.json); the per-clip "
            "records tell which"
        )
    return "\n".join(lines)


def parse_args(argv: list[str]) -> dict[str, str]:
    """``key=value`` arguments over ``FIELDS``; ValueError (one line) on anything else."""
    from chip.utils.config import key_value_args

    args = key_value_args(argv, FIELDS)
    for key in ("clips", "num_envs"):
        if not args[key].isdigit() or (key == "num_envs" and int(args[key]) < 1):
            raise ValueError(f"field '{key}': expected an integer >= {0 if key == 'clips' else 1}, got {args[key]!r}")
    if args["horizon_s"]:
        try:
            if not float(args["horizon_s"]) > 0:
                raise ValueError
        except ValueError:
            raise ValueError(f"field 'horizon_s': expected a number > 0, got {args['horizon_s']!r}") from None
    return args


CPU_KIND, REPORT_KIND = "chip.sim2sim.cpu", "chip.sim2sim"  # the ``kind`` of the two reports (what may be replaced)


def check_outputs(out_dir: Path, names: list[str]) -> None:
    """``OutputExists`` / ``WriteFailed`` (one line) when an output would replace a file this script did not write
    (``refuse_to_replace``: one of its own kind) or ``out_dir`` takes no files."""
    from chip.utils.checkpoint import check_writable_dir, refuse_to_replace

    for name in names:
        refuse_to_replace(out_dir / f"{name}_cpu.json", CPU_KIND, "output")
    refuse_to_replace(out_dir / "sim2sim.json", REPORT_KIND, "output")
    check_writable_dir(out_dir, "out_dir")


def run(args: dict[str, str]) -> dict[str, dict]:
    """Re-evaluate and compare every committed expert; writes ``out_dir/<expert>_cpu.json`` and
    ``out_dir/sim2sim.json``; returns {expert: comparison}."""
    from chip.eval.tracking import write_report

    root = Path(args["checkpoints"])
    root = root if root.is_absolute() or root.exists() else ROOT / root
    out_dir = Path(args["out_dir"])
    experts = committed_experts(root)
    check_outputs(out_dir, [name for name, _, _ in experts])  # before any re-evaluation, never after
    results = {}
    for name, policy, eval_json in experts:
        try:
            gpu = json.loads(eval_json.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{eval_json}: not a JSON eval report ({type(e).__name__}: {e})") from None
        if not isinstance(gpu, dict):
            raise ValueError(f"{eval_json}: expected a JSON object (the report of scripts/eval.py)")
        if not isinstance(gpu.get("episodes"), list):
            raise ValueError(f"{eval_json}: field 'episodes' missing; expected the per-clip list of scripts/eval.py")
        horizon = float(args["horizon_s"]) if args["horizon_s"] else float(gpu["horizon_s"])
        print(
            f"[sim2sim] {name}: CPU (C MuJoCo) re-evaluation of {policy}, horizon {horizon:g} s, "
            f"{args['clips'] if args['clips'] != '0' else 'all'} clips ...",
            flush=True,
        )
        cpu = cpu_reevaluate(policy, args["corpus"] or None, int(args["clips"]), horizon, int(args["num_envs"]))
        write_report(out_dir / f"{name}_cpu.json", {"kind": CPU_KIND, **cpu})
        results[name] = compare_reports(gpu, cpu)
    write_report(out_dir / "sim2sim.json", {"kind": REPORT_KIND, "tolerances": TOLERANCES.__dict__, "experts": results})
    return results


def main(argv: list[str]) -> int:
    from chip.stages.run_control import USER_ERRORS

    try:
        args = parse_args(argv)
        results = run(args)
    except (*USER_ERRORS, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(format_table(results))
    print(f"[sim2sim] per-clip records in {args['out_dir']}/sim2sim.json")
    return 0 if all(r["passed"] for r in results.values()) else 1


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main(sys.argv[1:]))
