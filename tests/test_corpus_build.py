"""Corpus pieces: footstep planner, room paths through gaps, corpus files + yaml + statistics, rendering."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from chip.assets.scenes import get_scene
from chip.motion.clip import MotionClip
from chip.motion.procedural import base
from chip.motion.procedural.corpus import WEIGHTS, build_corpus
from chip.motion.procedural.footsteps import FOOT_OFFSET, MIN_WIDTH, plan_footsteps
from chip.motion.procedural.planning import MIN_CLEARANCE, plan_path, sideways_offsets


def test_weights_follow_the_paper():
    assert WEIGHTS["locomotion"] == 0.05 and WEIGHTS["box_transport"] == 0.05 and WEIGHTS["scene"] == 0.45
    objs = sum(WEIGHTS[c] for c in ("trashcan", "plasticbox", "largetable", "woodchair"))
    assert objs == pytest.approx(0.45) and sum(WEIGHTS.values()) == pytest.approx(1.0)


def test_footsteps_alternate_keep_stance_still_and_stand_when_idle():
    fps = 50.0
    xy, yaw = base.integrate_commands([(1.0, 0, 0, 0), (3.0, 0.8, 0, 0), (2.0, 0, 0, 0)], fps)
    plan = plan_footsteps(xy, yaw, fps)
    feet = [k for k, _, _ in plan.steps]
    assert len(feet) >= 6 and all(a != b for a, b in zip(feet[:-1], feet[1:]))  # strictly alternating
    for k in range(2):  # a foot never moves while it is planted
        planted = plan.contact[:, k]
        moves = np.linalg.norm(np.diff(plan.pos[:, k, :2], axis=0), axis=1)
        assert moves[planted[1:] & planted[:-1]].max() < 1e-12
    assert plan.pos[..., 2].max() == pytest.approx(plan.pos[0, 0, 2] + 0.07, abs=2e-3)  # swing apex
    # no step before the base is about to move (look-ahead: swing + half a stance, < 0.9 s), none at the end
    t_move = int(np.argmax(np.linalg.norm(xy - xy[0], axis=1) > 0.03))
    assert 0 < plan.steps[0][1] and plan.steps[0][1] >= t_move - 0.9 * fps
    assert plan.contact[-int(fps) :].all()
    # feet end side by side under the final base pose
    lateral = plan.pos[-1, 0, 1] - plan.pos[-1, 1, 1]
    assert lateral == pytest.approx(2 * FOOT_OFFSET[1], abs=0.03) and lateral >= MIN_WIDTH


def test_path_crosses_the_gap_with_clearance_and_turns_sideways():
    scene = get_scene("room_003")
    gap = scene.gaps[0]
    n = gap[3:5]
    pts = scene.spawn_points(200, seed=0)
    side = (pts - gap[:2]) @ n
    a, b = pts[np.argmax(side)], pts[np.argmin(side)]
    path = plan_path(scene, a, b)
    assert path is not None and np.allclose(path[0], a, atol=0.05) and np.allclose(path[-1], b, atol=0.05)
    assert scene.clearance_at(path).min() >= MIN_CLEARANCE - 0.035
    crossing = np.nonzero(np.diff(np.sign((path - gap[:2]) @ n)))[0][0]
    assert np.linalg.norm(path[crossing] - gap[:2]) < gap[2] / 2  # through the opening
    offset = sideways_offsets(scene, path, 1.0)
    dense = base.resample_polyline(path, 0.01)
    at_gap = np.argmin(np.linalg.norm(dense - gap[:2], axis=1))
    assert offset[at_gap] == pytest.approx(np.pi / 2)


def test_build_corpus_writes_clips_yaml_and_stats(tmp_path):
    from chip.motion.library import discover_sources

    counts = {"locomotion": 1, "scene": 1, "woodchair": 1}
    stats = build_corpus(tmp_path, seed=3, workers=2, counts=counts)
    src = yaml.safe_load((tmp_path / "corpus.yaml").read_text())["sources"]
    assert [s["name"] for s in src] == list(counts)
    assert all(s["weight"] == WEIGHTS[s["name"]] for s in src)
    sources = discover_sources(tmp_path)
    assert {s.name: len(s.files) for s in sources} == counts
    clip = MotionClip.load(sources[2].files[0])
    assert clip.category == "woodchair" and clip.name == "woodchair_0000"
    js = json.loads((tmp_path / "stats.json").read_text())
    assert js == json.loads(json.dumps(stats))
    assert js["total"]["files"] == 3 and js["sources"]["scene"]["has_scene"]
    hours = sum(MotionClip.load(f).duration for s in sources for f in s.files) / 3600
    assert js["total"]["total_h"] == pytest.approx(hours, rel=1e-6)
    table = (tmp_path / "stats.md").read_text()
    assert "| `woodchair` | 1 | 0.1125 |" in table and "dropped: 0" in table
    quality = json.loads((tmp_path / "quality.json").read_text())
    assert all(r["attempts"][-1]["passed"] for r in quality)


def test_render_fallback_sheet(tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "render_motion", Path(__file__).parents[1] / "scripts" / "render_motion.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    t = 30
    clip = MotionClip(
        fps=50.0,
        root_pos=np.tile([0.0, 0.0, 0.757], (t, 1)),
        root_quat=np.tile([1.0, 0, 0, 0], (t, 1)),
        joint_pos=np.zeros((t, 29)),
        category="locomotion",
    )
    path = clip.save(tmp_path / "c.npz")
    mod.main([str(path), "--sheet", str(tmp_path / "s.png"), "--fallback", "--tiles", "3"])
    assert (tmp_path / "s.png").stat().st_size > 1000


def test_render_gl_sheet_in_a_subprocess(tmp_path):
    """MuJoCo offscreen rendering (OSMesa) of a clip with an object; skipped where no GL backend exists."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    t = 10
    clip = MotionClip(
        fps=50.0,
        root_pos=np.tile([0.0, 0.0, 0.757], (t, 1)),
        root_quat=np.tile([1.0, 0, 0, 0], (t, 1)),
        joint_pos=np.zeros((t, 29)),
        category="box_transport",
        object_names=("box",),
        object_assets=("box",),
        object_pos=np.tile([0.6, 0.0, 0.2], (1, t, 1)),
        object_quat=np.tile([1.0, 0, 0, 0], (1, t, 1)),
    )
    path = clip.save(tmp_path / "c.npz")
    script = Path(__file__).parents[1] / "scripts" / "render_motion.py"
    env = dict(os.environ, MUJOCO_GL="osmesa", PYOPENGL_PLATFORM="osmesa")
    cmd = [sys.executable, str(script), str(path), "--sheet", str(tmp_path / "s.png"), "--tiles", "2"]
    out = subprocess.run(cmd + ["--size", "64", "48"], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    if "rendering failed" in out.stdout:
        pytest.skip("no MuJoCo GL backend (OSMesa) on this machine")
    from PIL import Image

    img = np.asarray(Image.open(tmp_path / "s.png"))
    assert img.shape[:2] == (48, 128) and img.std() > 1.0
