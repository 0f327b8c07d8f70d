"""Benchmark ``MotionLibrary.query``: frame lookups per second at several batch sizes.

    python scripts/bench_motion.py --device cuda            # synthetic corpus, 200 clips x 10 s
    python scripts/bench_motion.py --device cpu --corpus data/corpus --queries 1024 4096

Without ``--corpus`` it synthesises random-but-valid clips in memory (so it runs on a bare GPU host). Each
measurement: warm-up calls, then ``--iters`` timed calls on fresh random (clip, time) batches generated up
front, with CUDA synchronisation around the timed region (``--cuda-graph`` adds a graph-replay timing). Writes
``docs/benchmarks/motion.json``:
``{"device", "date", "results": [{"num_queries", "lookups_per_s"}], ...}``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time
from pathlib import Path

import torch

from chip import REPO_ROOT
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import random_clips

OUT = REPO_ROOT / "docs" / "benchmarks" / "motion.json"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench(lib: MotionLibrary, num_queries: int, iters: int, warmup: int, seed: int = 0) -> float:
    """Frame lookups per second of ``lib.query`` at ``num_queries`` per call."""
    gen = torch.Generator(device=lib.device).manual_seed(seed)
    batches = [lib.sample(num_queries, generator=gen) for _ in range(min(iters, 16))]
    for i in range(warmup):
        lib.query(*batches[i % len(batches)])
    _sync(lib.device)
    start = time.perf_counter()
    for i in range(iters):
        lib.query(*batches[i % len(batches)])
    _sync(lib.device)
    return num_queries * iters / (time.perf_counter() - start)


def bench_cuda_graph(lib: MotionLibrary, num_queries: int, iters: int, warmup: int, seed: int = 0) -> float:
    """Like ``bench`` but replaying ``query`` captured in a CUDA graph (inputs copied into static buffers)."""
    gen = torch.Generator(device=lib.device).manual_seed(seed)
    batches = [lib.sample(num_queries, generator=gen) for _ in range(min(iters, 16))]
    ids, times = batches[0][0].clone(), batches[0][1].clone()
    stream = torch.cuda.Stream(lib.device)
    stream.wait_stream(torch.cuda.current_stream(lib.device))
    with torch.cuda.stream(stream):
        for _ in range(max(warmup, 3)):
            lib.query(ids, times)
    torch.cuda.current_stream(lib.device).wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        lib.query(ids, times)
    _sync(lib.device)
    start = time.perf_counter()
    for i in range(iters):
        ids.copy_(batches[i % len(batches)][0])
        times.copy_(batches[i % len(batches)][1])
        graph.replay()
    _sync(lib.device)
    return num_queries * iters / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--corpus", default=None, help="corpus directory or yaml (default: synthetic)")
    p.add_argument("--clips", type=int, default=200, help="synthetic clips")
    p.add_argument("--seconds", type=float, default=10.0, help="synthetic clip length")
    p.add_argument("--queries", type=int, nargs="+", default=[1024, 4096, 16384])
    p.add_argument("--iters", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--cuda-graph", action="store_true", help="also time query replayed from a CUDA graph")
    p.add_argument("--out", type=Path, default=OUT)
    a = p.parse_args(argv)
    device = torch.device(a.device)
    corpus = a.corpus or random_clips(a.clips, a.seconds)
    start = time.perf_counter()
    lib = MotionLibrary(corpus, device)
    _sync(device)
    load_s = time.perf_counter() - start
    name = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"
    )
    results = []
    for n in a.queries:
        rate = bench(lib, n, a.iters, a.warmup)
        results.append({"num_queries": n, "lookups_per_s": rate})
        msg = f"{name}: {n:>6d} queries/call  {rate / 1e6:8.3f} M lookups/s"
        if a.cuda_graph and device.type == "cuda":
            results[-1]["lookups_per_s_cuda_graph"] = graph_rate = bench_cuda_graph(lib, n, a.iters, a.warmup)
            msg += f"   (CUDA graph {graph_rate / 1e6:8.3f} M/s)"
        print(msg)
    report = {
        "device": name,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "torch": torch.__version__,
        "corpus": str(a.corpus) if a.corpus else f"synthetic {a.clips} clips x {a.seconds} s",
        "num_clips": lib.num_clips,
        "num_frames": lib.num_frames,
        "load_s": load_s,
        "iters": a.iters,
        "results": results,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
