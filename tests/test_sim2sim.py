"""Sim-to-sim (scripts/sim2sim.py): the committed trashcan expert re-evaluated on the CPU (C MuJoCo) agrees with
its committed GPU (MuJoCo-Warp) eval JSON, clip for clip, on two clips generated here; the comparison rules
are checked on hand-made reports.

What the CI test compares: clips trashcan_0000 and trashcan_0001, regenerated deterministically (seed 0, as
``scripts/make_data.py`` makes them: ``chip.motion.procedural.corpus._run_job``; identical bytes to the default
corpus, checked 2026-12-17), over a 4.5 s horizon. trashcan_0001 ended on the GPU at step 196 (3.9 s,
body_position): its whole record is compared (steps, reason, MPJPE). trashcan_0000 ran 812 steps on the GPU: the
CPU must survive the 4.5 s (225 steps). If the trashcan generator changes, these clips change and the committed
eval JSON no longer describes them: the test then fails and says so.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
CKPT_DIR = ROOT / "checkpoints" / "trashcan"
_spec = importlib.util.spec_from_file_location("sim2sim", ROOT / "scripts" / "sim2sim.py")
sim2sim = importlib.util.module_from_spec(_spec)
sys.modules["sim2sim"] = sim2sim  # its dataclasses look their module up
_spec.loader.exec_module(sim2sim)

CLIPS = (0, 1)
HORIZON_S = 4.5


def episode(clip: str, success: bool, steps: int, mpjpe: float, termination: str | None = None) -> dict:
    return {"clip": clip, "success": success, "steps": steps, "mpjpe_m": mpjpe, "termination": termination}


def report(horizon_s: float, *episodes: dict) -> dict:
    return {"horizon_s": horizon_s, "episodes": list(episodes), "dt_s": 0.02}


def test_comparison_rules_on_hand_made_reports():
    gpu = report(
        20.0,
        episode("a", True, 1000, 0.040),
        episode("b", False, 100, 0.050),
        episode("c", True, 800, 0.030),
        episode("d", False, 600, 0.060),
    )
    same = report(
        20.0,
        episode("a", True, 1000, 0.042),
        episode("b", False, 120, 0.051),
        episode("c", True, 800, 0.031),
        episode("d", False, 590, 0.070),
        episode("e", False, 3, 0.1),
    )
    r = sim2sim.compare_reports(gpu, same)
    assert r["passed"] and r["clips_compared"] == 4 and r["outcome_agreement"] == 4 and r["clips_cpu_only"] == ["e"]
    # a; b and d failed on both (d drifted 10 mm after diverging, as chaotic failures do): not per-clip compared
    assert r["max_clip_mpjpe_diff_m"] == pytest.approx(0.002)
    assert r["mean_mpjpe_diff_m"] == pytest.approx(abs(0.045 - 0.0485))  # (4+5+3+6)/4 vs (4.2+5.1+3.1+7)/4 cm
    flipped = copy.deepcopy(same)
    flipped["episodes"][2] = episode("c", False, 400, 0.031)  # 3/4 = 75 % < 90 %
    assert not sim2sim.compare_reports(gpu, flipped)["passed"]
    drift = copy.deepcopy(same)
    drift["episodes"][0]["mpjpe_m"] = 0.0451  # a: 5.1 mm > 5 mm
    out = sim2sim.compare_reports(gpu, drift)
    assert not out["passed"] and "per-clip" in out["failures"][0] and "(a)" in out["failures"][0]
    # a shorter CPU horizon (5 s = 250 steps): a GPU episode past it counts as survived, MPJPE not compared
    short = report(5.0, episode("a", True, 250, 0.090), episode("b", False, 100, 0.050), episode("d", True, 250, 0.2))
    r = sim2sim.compare_reports(gpu, short)
    assert r["passed"] and [x["complete"] for x in r["rows"]] == [False, True, False]
    assert r["rows"][2]["gpu_success"] is True  # d failed on the GPU at 600 steps > 250: survived the 5 s
    assert r["mean_mpjpe_diff_m"] == pytest.approx(0.0)  # only b is complete
    assert not sim2sim.compare_reports(gpu, report(5.0, episode("a", False, 200, 0.04)))["passed"]
    assert not sim2sim.compare_reports(gpu, report(20.0, episode("z", True, 1000, 0.04)))["passed"]  # none in common


@pytest.fixture(scope="module")
def trashcan_corpus(tmp_path_factory) -> Path:
    from chip.motion.procedural.corpus import Job, _run_job

    out = tmp_path_factory.mktemp("corpus")
    for i in CLIPS:
        assert "path" in _run_job(Job("trashcan", i, 0, str(out))), f"trashcan_{i:04d} was not generated"
    return out


@pytest.mark.skipif(not (CKPT_DIR / "eval.json").is_file(), reason="no committed checkpoints/trashcan")
def test_cpu_reevaluation_matches_the_committed_gpu_eval(trashcan_corpus, tmp_path):
    gpu = json.loads((CKPT_DIR / "eval.json").read_text())
    cpu = sim2sim.cpu_reevaluate(CKPT_DIR / "policy.pt", str(trashcan_corpus), len(CLIPS), HORIZON_S, num_envs=2)
    assert cpu["sim_backend"] == "MujocoSimulator" and cpu["device"] == "cpu"
    assert [e["clip"] for e in cpu["episodes"]] == ["trashcan_0000", "trashcan_0001"]
    result = sim2sim.compare_reports(gpu, cpu)
    assert result["passed"], sim2sim.format_table({"trashcan": result})
    g = {e["clip"]: e for e in gpu["episodes"]}
    c = {e["clip"]: e for e in cpu["episodes"]}
    # the GPU record of trashcan_0001 (recorded): body_position at step 196, MPJPE 0.0524 m
    assert (g["trashcan_0001"]["steps"], g["trashcan_0001"]["termination"]) == (196, "body_position")
    assert c["trashcan_0001"]["termination"] == "body_position" and abs(c["trashcan_0001"]["steps"] - 196) <= 5, (
        "the CPU re-evaluation of trashcan_0001 differs from the committed GPU record (was the generator changed?)"
    )
    assert c["trashcan_0001"]["mpjpe_m"] == pytest.approx(g["trashcan_0001"]["mpjpe_m"], abs=0.005)
    assert c["trashcan_0000"]["success"] and c["trashcan_0000"]["steps"] == 225
