"""scripts/gpu/bench_concurrency.py with a stand-in Stage I that reports a known env steps/s per expert."""

from __future__ import annotations

import importlib.util
import json
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FAKE_TRAIN = """
import sys, time
args = dict(a.split("=", 1) for a in sys.argv[1:])
rate = {"hsi": 3000, "plasticbox": 2000}[args["expert"]]
try:
    for i in range(100000):
        print(f"   Steps per second: {1 if i < 2 else rate} ", flush=True)  # the first reports: compile time
        time.sleep(0.02)
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_per_expert_and_summed_rates_skip_the_warmup_reports(tmp_path):
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    (repo / "scripts" / "train.py").write_text(textwrap.dedent(FAKE_TRAIN))
    (repo / "scripts" / "gpu").mkdir()
    (repo / "scripts" / "gpu" / "bench_concurrency.py").symlink_to(ROOT / "scripts" / "gpu" / "bench_concurrency.py")
    spec = importlib.util.spec_from_file_location(
        "bench_concurrency", repo / "scripts" / "gpu" / "bench_concurrency.py"
    )
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "c.json"
    rc = bench.main(
        [
            "--counts",
            "1,2",
            "--experts",
            "hsi,plasticbox",
            "--seconds",
            "3",
            "--warmup",
            "2",
            "--device",
            "cpu",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    report = json.loads(out.read_text())
    one, two = report["counts"]["1"], report["counts"]["2"]
    assert one["experts"]["hsi"]["env_steps_per_s"] == 3000 and one["total_env_steps_per_s"] == 3000
    assert {e: v["env_steps_per_s"] for e, v in two["experts"].items()} == {"hsi": 3000, "plasticbox": 2000}
    assert two["total_env_steps_per_s"] == 5000 and report["best_count"] == 2
    assert all(v["exit_code"] == 130 for v in two["experts"].values())  # stopped by SIGINT, not killed
    assert bench.main(["--counts", "3", "--experts", "hsi,plasticbox", "--out", str(out)]) == 1
