"""bench_motion.py runs end to end on CPU with a tiny synthetic corpus and writes the documented JSON."""

from __future__ import annotations

import importlib.util
import json

from chip import REPO_ROOT
from chip.motion.synthetic import random_clips


def test_synthetic_clips_are_valid_and_varied():
    clips = random_clips(4, seconds=1.0)
    assert [c.num_frames for c in clips] == [51] * 4
    assert [c.num_objects for c in clips] == [0, 1, 0, 1]
    assert clips[0].scene_id == "room_000" and clips[1].category == "box_transport"
    assert abs(clips[0].joint_pos - clips[2].joint_pos).max() > 0.01


def test_bench_writes_json(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_motion", REPO_ROOT / "scripts" / "bench_motion.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "motion.json"
    bench.main(
        [
            "--device",
            "cpu",
            "--clips",
            "3",
            "--seconds",
            "1",
            "--queries",
            "8",
            "32",
            "--iters",
            "3",
            "--warmup",
            "1",
            "--out",
            str(out),
        ]
    )
    report = json.loads(out.read_text())
    assert report["device"].startswith("cpu") and report["date"]
    assert [r["num_queries"] for r in report["results"]] == [8, 32]
    assert all(r["lookups_per_s"] > 0 for r in report["results"])
