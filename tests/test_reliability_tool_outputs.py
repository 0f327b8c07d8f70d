"""Issue 29 §2 (last item) and §5: the importer and ``scripts/sim2sim.py`` never replace a file their command did
not create; sim2sim names a non-JSON eval.json. Run from the real command line (``tests/cli.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from chip.motion.clip import MotionClip
from chip.robot import g1
from tests.cli import run_script


def _bm_file(path: Path, frames: int = 11) -> Path:
    """A beyondmimic npz: fps + full qpos (T, 36) of the standing G1."""
    qpos = np.concatenate(
        [
            np.tile(g1.STAND_ROOT_POS, (frames, 1)),
            np.tile([1.0, 0, 0, 0], (frames, 1)),
            np.tile(g1.DEFAULT_JOINT_POS, (frames, 1)),
        ],
        axis=1,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, fps=np.array(50.0), joint_pos=qpos)
    return path


def _one_error_line(out) -> str:
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 1 and len(lines) == 1 and lines[0].startswith("error: "), out.stderr[-2000:]
    return lines[0]


def test_the_importer_replaces_only_clips(tmp_path):
    src = _bm_file(tmp_path / "in" / "walk.npz")
    foreign = tmp_path / "out.npz"
    np.savez(foreign, weights=np.ones(3))  # another program's .npz
    out = run_script("import_motion.py", "--format", "beyondmimic", str(src), str(foreign), full_error=False)
    assert "out.npz exists and is not a CHIP clip" in _one_error_line(out)
    assert list(np.load(foreign).keys()) == ["weights"]
    # directory mode: one foreign file among the outputs refuses the whole import before anything is written
    (tmp_path / "in" / "run.npz").write_bytes(src.read_bytes())
    dst = tmp_path / "dst"
    dst.mkdir()
    (dst / "walk.npz").write_text("my notes")
    out = run_script("import_motion.py", "--format", "beyondmimic", str(tmp_path / "in"), str(dst), full_error=False)
    assert "walk.npz exists and is not a CHIP clip" in _one_error_line(out)
    assert sorted(p.name for p in dst.iterdir()) == ["walk.npz"] and (dst / "walk.npz").read_text() == "my notes"
    # a clip it wrote (or any CHIP clip) is replaced: re-importing works
    good = tmp_path / "clip.npz"
    for _ in range(2):
        out = run_script("import_motion.py", "--format", "beyondmimic", str(src), str(good))
        assert out.returncode == 0, out.stderr[-2000:]
    assert MotionClip.load(good).num_frames >= 2


def _checkpoints(root: Path, eval_text: str) -> Path:
    (root / "trashcan").mkdir(parents=True)
    (root / "trashcan" / "policy.pt").write_bytes(b"not loaded before the outputs are checked")
    (root / "trashcan" / "eval.json").write_text(eval_text)
    return root


def test_sim2sim_never_replaces_a_foreign_output_and_names_a_bad_eval(tmp_path):
    root = _checkpoints(tmp_path / "ckpts", json.dumps({"episodes": [], "horizon_s": 1.0}))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    for name in ("sim2sim.json", "trashcan_cpu.json"):
        target = out_dir / name
        target.write_text('{"notes": "mine"}')
        out = run_script("sim2sim.py", f"checkpoints={root}", f"out_dir={out_dir}", full_error=False)
        assert f"output {target} exists and is not a file this command wrote" in _one_error_line(out)
        assert target.read_text() == '{"notes": "mine"}'
        target.unlink()
    bad = _checkpoints(tmp_path / "bad", "{not json")
    out = run_script("sim2sim.py", f"checkpoints={bad}", f"out_dir={out_dir}", full_error=False)
    assert f"{bad / 'trashcan' / 'eval.json'}: not a JSON eval report" in _one_error_line(out)
