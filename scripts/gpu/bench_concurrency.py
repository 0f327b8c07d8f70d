#!/usr/bin/env python
"""Several Stage-I experts training at once on one GPU: env steps/s per expert and together (issue 28 §2).

    python scripts/gpu/bench_concurrency.py --counts 1,2,4,6 --seconds 150 --corpus /tmp/corpus \\
        --out docs/benchmarks/concurrency.json

For each count n, n ``scripts/train.py stage=1`` processes (the first n of ``--experts``) train from scratch at
``--num-envs`` for ``--seconds``; each one's rsl-rl "Steps per second" reports after ``--warmup`` iterations are
averaged (the first iterations hold the MJWarp compile and graph capture), then all are stopped with SIGINT.
The JSON records the device, commit and command, per count the per-expert and summed env steps/s, and the count
with the highest sum (the hold's default). Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).absolute().parents[2]
SPS = re.compile(r"Steps per second:\s+(\d+)")
DEFAULT_EXPERTS = "hsi,plasticbox,largetable,woodchair,trashcan,locomotion"


def steps_per_second(log: Path, warmup: int) -> tuple[float, int]:
    """(mean of the reports after the first ``warmup``, number of reports used) from an rsl-rl log."""
    values = [float(v) for v in SPS.findall(log.read_text(errors="replace"))] if log.is_file() else []
    used = values[warmup:]
    return (statistics.fmean(used) if used else 0.0), len(used)


def _default_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def run_count(experts: list[str], args: argparse.Namespace, work: Path) -> dict:
    procs, logs = [], []
    for e in experts:
        run_dir = work / f"n{len(experts)}_{e}"
        log = work / f"n{len(experts)}_{e}.log"
        cmd = [
            sys.executable,
            str(REPO / "scripts" / "train.py"),
            "stage=1",
            f"expert={e}",
            f"device={args.device}",
            f"num_envs={args.num_envs}",
            "max_iterations=1000000",
            "save_interval=1000000",
            f"run_dir={run_dir}",
            f"corpus={args.corpus}",
        ]
        with open(log, "wb") as f:
            procs.append(
                subprocess.Popen(
                    cmd,
                    cwd=REPO,
                    stdout=f,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,
                    preexec_fn=_default_signals,
                )
            )
        logs.append(log)
    time.sleep(args.seconds)
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        try:
            p.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    per = {}
    for e, log, p in zip(experts, logs, procs):
        sps, n = steps_per_second(log, args.warmup)
        per[e] = {"env_steps_per_s": round(sps), "reports_used": n, "exit_code": p.returncode}
    total = sum(v["env_steps_per_s"] for v in per.values())
    return {"experts": per, "total_env_steps_per_s": total, "complete": all(v["reports_used"] for v in per.values())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", default="1,2,4,6")
    ap.add_argument("--experts", default=DEFAULT_EXPERTS)
    ap.add_argument("--seconds", type=float, default=150.0)
    ap.add_argument("--warmup", type=int, default=10, help="reports skipped per process (compile, capture)")
    ap.add_argument("--num-envs", type=int, default=4096)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--corpus", default="data/corpus")
    ap.add_argument("--out", default="docs/benchmarks/concurrency.json")
    args = ap.parse_args(argv)
    experts = [e for e in args.experts.split(",") if e]
    counts = [int(c) for c in args.counts.split(",") if c]
    if not counts or min(counts) < 1 or max(counts) > len(experts):
        print(
            f"error: --counts {args.counts}: each count must be in [1, {len(experts)}] (the --experts given)",
            file=sys.stderr,
        )
        return 1
    device_name = args.device
    try:
        import torch

        if args.device.startswith("cuda") and torch.cuda.is_available():
            device_name = torch.cuda.get_device_name(0)
    except ImportError:
        pass
    results = {}
    with tempfile.TemporaryDirectory(prefix="chip_concurrency_") as tmp:
        for n in counts:
            results[str(n)] = run_count(experts[:n], args, Path(tmp))
            print(
                f"{n} expert(s): {results[str(n)]['total_env_steps_per_s']} env steps/s together; "
                + ", ".join(f"{e} {v['env_steps_per_s']}" for e, v in results[str(n)]["experts"].items()),
                flush=True,
            )
    complete = {n: r for n, r in results.items() if r["complete"]}
    best = max(complete, key=lambda n: complete[n]["total_env_steps_per_s"]) if complete else None
    report = {
        "device": device_name,
        "commit": os.environ.get("CHIP_COMMIT", ""),
        "date": time.strftime("%Y-%m-%d"),
        "command": "python scripts/gpu/bench_concurrency.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "num_envs": args.num_envs,
        "seconds_per_count": args.seconds,
        "warmup_reports": args.warmup,
        "counts": results,
        "best_count": int(best) if best else None,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {out}; highest total at {best} expert(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
