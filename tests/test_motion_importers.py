"""Importers: files written independently in each source format (raw numpy / pickle / csv) round-trip."""

from __future__ import annotations

import csv
import importlib.util
import pickle
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from chip import REPO_ROOT
from chip.motion.clip import MotionClip, MotionFormatError
from chip.motion.importers import (
    ISAACLAB_BODY_ORDER,
    ISAACLAB_JOINT_ORDER,
    JOINT_BODY,
    ClipMeta,
    import_file,
    import_path,
)
from chip.motion.kinematics import clip_kinematics
from chip.robot import g1

_spec = importlib.util.spec_from_file_location("import_motion", REPO_ROOT / "scripts" / "import_motion.py")
_cli = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_cli)
import_main = _cli.main

RNG = np.random.default_rng(0)
PHASE = RNG.uniform(0, 2 * np.pi, 29)


def _truth(fps: float, frames: int):
    """Ground-truth root pose (wxyz) and joints (Unitree order) of a smooth turning walk."""
    t = np.arange(frames) / fps
    yaw, pitch = 0.8 * t, 0.1 * np.sin(t)
    # q = yaw about z then pitch about y (Hamilton product written out by hand)
    cy, sy, cp, sp = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    quat = np.stack([cy * cp, -sy * sp, cy * sp, sy * cp], axis=1)
    pos = np.stack([0.5 * t, 0.2 * np.sin(t), 0.74 + 0.01 * np.cos(4 * t)], axis=1)
    joints = g1.DEFAULT_JOINT_POS + 0.25 * np.sin(1.5 * t[:, None] + PHASE)
    return pos, quat, joints


def _xyzw(q):
    return q[:, [1, 2, 3, 0]]


def _mj_bodies(pos, quat, joints):
    """Body positions/quats (T, 30, ...) by C MuJoCo mj_forward on the qpos."""
    model = g1.load_model()
    data = mujoco.MjData(model)
    bp, bq = [], []
    for p, q, j in zip(pos, quat, joints):
        data.qpos[:] = np.concatenate([p, q, j])
        mujoco.mj_forward(model, data)
        bp.append(data.xpos[1:].copy())
        bq.append(data.xquat[1:].copy())
    return np.array(bp), np.array(bq)


def _assert_matches(clip: MotionClip, pos, quat, joints, every: int = 1, atol: float = 1e-6):
    """Clip frames k*every... equal truth frames; quaternions compared up to sign."""
    n = len(pos)
    np.testing.assert_allclose(clip.root_pos[: n * every : every][:n], pos, atol=atol)
    np.testing.assert_allclose(clip.joint_pos[: n * every : every][:n], joints, atol=atol)
    dots = np.abs(np.sum(clip.root_quat[: n * every : every][:n] * quat, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=atol)


# ---------------------------------------------------------------------------------------------- beyondmimic
def test_beyondmimic_29_joints_named_and_permuted_bodies(tmp_path):
    pos, quat, joints = _truth(50.0, 40)
    body_pos, body_quat = _mj_bodies(pos, quat, joints)
    jperm, bperm = RNG.permutation(29), np.roll(np.arange(30), 5)  # pelvis is not the first body on file
    path = tmp_path / "bm.npz"
    np.savez(
        path,
        fps=np.array([50]),
        joint_pos=joints[:, jperm].astype(np.float32),
        joint_vel=np.gradient(joints, axis=0)[:, jperm],
        joint_names=np.array(g1.JOINT_NAMES)[jperm],
        body_pos_w=body_pos[:, bperm],
        body_quat_w=body_quat[:, bperm],
        body_names=np.array(g1.BODY_NAMES)[bperm],
    )
    clip = import_file(path, "beyondmimic", ClipMeta(category="locomotion", source="bm"))
    assert clip.fps == 50.0 and clip.num_frames == 40  # 50 Hz frames kept
    _assert_matches(clip, pos, quat, joints, atol=1e-6)
    # FK on the imported joints reproduces the bodies C MuJoCo computed from the original qpos
    kin = clip_kinematics(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps)
    np.testing.assert_allclose(kin.body_pos, body_pos, atol=1e-5)  # float32 joints on file


def test_beyondmimic_isaaclab_joint_order_detected_by_fk(tmp_path):
    assert sorted(ISAACLAB_JOINT_ORDER) == sorted(g1.JOINT_NAMES)
    assert ISAACLAB_JOINT_ORDER[:3] == ("left_hip_pitch_joint", "right_hip_pitch_joint", "waist_yaw_joint")
    assert ISAACLAB_JOINT_ORDER[-1] == "right_wrist_yaw_joint"
    pos, quat, joints = _truth(50.0, 20)
    body_pos, body_quat = _mj_bodies(pos, quat, joints)
    isaac = [g1.JOINT_NAMES.index(n) for n in ISAACLAB_JOINT_ORDER]
    path = tmp_path / "isaac.npz"
    np.savez(
        path,
        fps=50,
        joint_pos=joints[:, isaac],
        body_pos_w=body_pos,
        body_quat_w=body_quat,
        body_names=np.array(g1.BODY_NAMES),
    )
    with pytest.raises(MotionFormatError, match="do not reproduce body_pos_w") as e:
        import_file(path, "beyondmimic")  # read as Unitree order: FK misses the stored bodies
    assert e.value.field == "joint_pos"
    clip = import_file(path, "beyondmimic", ClipMeta(joint_order="isaaclab"))
    _assert_matches(clip, pos, quat, joints, atol=1e-9)


def test_beyondmimic_body_order_reordered_by_name_established_or_refused(tmp_path):
    model = g1.load_model()
    for j in g1.JOINT_NAMES:  # each joint moves the body JOINT_BODY names (read off the MuJoCo model)
        assert model.body(model.jnt_bodyid[model.joint(j).id]).name == JOINT_BODY[j]
    # PhysX / IsaacLab breadth-first body order of the G1 (as IsaacLab's articulation lists it)
    assert ISAACLAB_BODY_ORDER[:7] == (
        "pelvis",
        "left_hip_pitch_link",
        "right_hip_pitch_link",
        "waist_yaw_link",
        "left_hip_roll_link",
        "right_hip_roll_link",
        "waist_roll_link",
    )
    assert ISAACLAB_BODY_ORDER[-2:] == ("left_wrist_yaw_link", "right_wrist_yaw_link")
    assert sorted(ISAACLAB_BODY_ORDER) == sorted(g1.BODY_NAMES)
    pos, quat, joints = _truth(50.0, 30)
    body_pos, body_quat = _mj_bodies(pos, quat, joints)
    isaac_b = [g1.BODY_NAMES.index(n) for n in ISAACLAB_BODY_ORDER]
    isaac_j = [g1.JOINT_NAMES.index(n) for n in ISAACLAB_JOINT_ORDER]

    def save(name, bodies, jcols=None, **extra):
        path = tmp_path / f"{name}.npz"
        np.savez(
            path,
            fps=50.0,
            joint_pos=joints[:, jcols if jcols is not None else slice(None)],
            body_pos_w=body_pos[:, bodies],
            body_quat_w=body_quat[:, bodies],
            **extra,
        )
        return path

    # named: PhysX body order and PhysX joint order, reordered by the names
    named = save(
        "named", isaac_b, isaac_j, body_names=np.array(ISAACLAB_BODY_ORDER), joint_names=np.array(ISAACLAB_JOINT_ORDER)
    )
    _assert_matches(import_file(named, "beyondmimic"), pos, quat, joints, atol=1e-9)
    # unnamed: PhysX body order established by FK (Unitree joint order), and both PhysX orders
    _assert_matches(import_file(save("physx_bodies", isaac_b), "beyondmimic"), pos, quat, joints, atol=1e-9)
    both = save("physx_both", isaac_b, isaac_j)
    with pytest.raises(MotionFormatError, match="no known body order.*it fits with --joint-order isaaclab") as e:
        import_file(both, "beyondmimic")
    assert e.value.field == "body_names"
    _assert_matches(import_file(both, "beyondmimic", ClipMeta(joint_order="isaaclab")), pos, quat, joints, atol=1e-9)
    # unnamed and in no known order (pelvis still first, the rest shuffled): refused, nothing imported
    shuffled = [0, *(1 + RNG.permutation(29))]
    with pytest.raises(MotionFormatError, match="cannot establish the body order") as e:
        import_file(save("shuffled", shuffled), "beyondmimic")
    assert e.value.field == "body_names" and "mujoco" in str(e.value) and "isaaclab" in str(e.value)
    extra_body = np.concatenate([body_pos, body_pos[:, :1]], axis=1)  # 31 columns: no known order has 31
    path = tmp_path / "b31.npz"
    np.savez(
        path,
        fps=50.0,
        joint_pos=joints,
        body_pos_w=extra_body,
        body_quat_w=np.concatenate([body_quat, body_quat[:, :1]], 1),
    )
    with pytest.raises(MotionFormatError, match="has 31 bodies, not the G1's 30: cannot establish"):
        import_file(path, "beyondmimic")


def test_beyondmimic_full_qpos_with_object_resampled(tmp_path):
    pos, quat, joints = _truth(30.0, 31)
    obj_pos = pos + [0.5, 0.0, -0.3]
    path = tmp_path / "bm36.npz"
    body_pos, body_quat = _mj_bodies(pos, quat, joints)  # unnamed bodies in MuJoCo order: FK-checked
    np.savez(
        path,
        fps=30.0,
        joint_pos=np.concatenate([pos, quat, joints], axis=1),
        body_pos_w=body_pos,
        body_quat_w=body_quat,
        object_pos_w=obj_pos,
        object_quat_w=quat,
    )
    clip = import_file(path, "beyondmimic", ClipMeta(category="box_transport", object_assets=("box",)))
    assert clip.fps == 50.0 and clip.num_frames == 51
    _assert_matches(clip, pos[::3], quat[::3], joints[::3], every=5, atol=1e-9)  # shared instants 0.1 s apart
    assert clip.object_assets == ("box",) and clip.object_pos.shape == (1, 51, 3)
    np.testing.assert_allclose(clip.object_pos[0, ::5], obj_pos[::3], atol=1e-9)


# ---------------------------------------------------------------------------------------------- omniretarget
def test_omniretarget_qpos_with_object(tmp_path):
    pos, quat, joints = _truth(50.0, 25)
    obj_pos, obj_quat = pos + [0.6, 0.0, 0.0], np.tile([0.0, 0.0, 0.0, 1.0], (25, 1))
    path = tmp_path / "omni.npz"
    np.savez(path, qpos=np.concatenate([pos, quat, joints, obj_pos, obj_quat], axis=1), fps=50)
    clip = import_file(path, "omniretarget", ClipMeta(category="largetable", object_assets=("largetable",)))
    _assert_matches(clip, pos, quat, joints, atol=1e-12)
    np.testing.assert_allclose(clip.object_pos[0], obj_pos, atol=1e-12)
    np.testing.assert_allclose(clip.object_quat[0], obj_quat, atol=1e-12)


def test_omniretarget_needs_fps(tmp_path):
    pos, quat, joints = _truth(50.0, 5)
    path = tmp_path / "omni.npz"
    np.savez(path, qpos=np.concatenate([pos, quat, joints], axis=1))
    with pytest.raises(MotionFormatError, match="fps") as e:
        import_file(path, "omniretarget")
    assert e.value.field == "fps"
    clip = import_file(path, "omniretarget", ClipMeta(fps=50.0))
    assert clip.num_frames == 5 and clip.num_objects == 0


# ---------------------------------------------------------------------------------------------- gmr
def _gmr_file(tmp_path, name="m.pkl", drop=(), **over):
    pos, quat, joints = _truth(30.0, 31)
    data = {
        "fps": 30,
        "root_pos": pos,
        "root_rot": _xyzw(quat),
        "dof_pos": joints,
        "local_body_pos": None,
        "link_body_list": None,
    }
    data.update(over)
    for k in drop:
        del data[k]
    path = tmp_path / name
    with open(path, "wb") as f:
        pickle.dump(data, f)
    return path, (pos, quat, joints)


def test_gmr_pickle_xyzw(tmp_path):
    path, (pos, quat, joints) = _gmr_file(tmp_path)
    clip = import_file(path, "gmr", ClipMeta(category="locomotion", name="walk"))
    assert clip.name == "walk" and clip.fps == 50.0 and clip.num_frames == 51
    _assert_matches(clip, pos[::3], quat[::3], joints[::3], every=5, atol=1e-12)


def test_gmr_refuses_code_in_pickle(tmp_path):
    path = tmp_path / "evil.pkl"
    with open(path, "wb") as f:
        pickle.dump({"fps": 30, "hook": print}, f)  # a callable: a real payload would run on plain pickle.load
    with pytest.raises(MotionFormatError, match="refusing"):
        import_file(path, "gmr")


class _Call:
    """Pickles as ``fn(*args)`` then ``__setstate__(state)``: lets a test write any pickle a file could hold."""

    def __init__(self, fn, args, state=None):
        self.fn, self.args, self.state = fn, args, state

    def __reduce__(self):
        return (self.fn, self.args) if self.state is None else (self.fn, self.args, self.state)


def _crafted_object_array_pickle(path):
    """A GMR-shaped pickle whose ``root_pos`` is a structured array with an object field over the bytes 'AAAA...'.

    The dtype's state declares flags 0, so numpy's ``ndarray.__setstate__`` takes raw bytes for it and any read
    of the field dereferences 0x4141414141414141: plain ``pickle.load`` (or an allow-list that lets
    ``numpy.dtype`` run) crashes the process with a segfault.
    """
    from numpy._core.multiarray import _reconstruct

    obj = _Call(np.dtype, ("O8", False, True), (3, "|", None, None, None, -1, -1, 63))
    void = _Call(np.dtype, ("V8", False, True), (3, "|", None, ("a",), {"a": (obj, 0)}, 8, 1, 0))
    arr = _Call(_reconstruct, (np.ndarray, (0,), b"b"), (1, (1,), void, False, b"\x41" * 8))
    path.write_bytes(pickle.dumps({"fps": 30.0, "root_pos": arr, "root_rot": arr, "dof_pos": arr}, protocol=2))
    return path


def test_gmr_refuses_crafted_object_dtype_without_crashing(tmp_path):
    evil = _crafted_object_array_pickle(tmp_path / "evil.pkl")
    # in a child process: the unsafe behaviour is a segfault, which must fail this test, not kill pytest
    proc = subprocess.run(
        [
            sys.executable,
            str(REPO_ROOT / "scripts" / "import_motion.py"),
            "--format",
            "gmr",
            str(evil),
            str(tmp_path / "out.npz"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {evil}: field '<file>'"), proc.stderr
    assert "refusing dtype 'V8'" in lines[0] and not (tmp_path / "out.npz").exists()
    # the bare object dtype and a protocol-5 buffer of it are refused the same way (no numpy callable runs)
    with pytest.raises(MotionFormatError, match="refusing dtype 'O8'"):
        _crafted = tmp_path / "obj.pkl"
        _crafted.write_bytes(pickle.dumps({"x": np.array([1.0, None], dtype=object)}))
        import_file(_crafted, "gmr")
    with pytest.raises(MotionFormatError, match="does not match shape"):  # bytes shorter than the shape says
        short = _Call(np.dtype, ("f8", False, True), (3, "<", None, None, None, -1, -1, 0))
        from numpy._core.multiarray import _reconstruct

        bad = _Call(_reconstruct, (np.ndarray, (0,), b"b"), (1, (1000,), short, False, b"\x00" * 8))
        (tmp_path / "short.pkl").write_bytes(pickle.dumps({"fps": 30.0, "root_pos": bad}))
        import_file(tmp_path / "short.pkl", "gmr")


@pytest.mark.parametrize("protocol", range(6))
def test_gmr_reads_numeric_arrays_of_every_pickle_protocol(tmp_path, protocol):
    pos, quat, joints = _truth(30.0, 31)
    data = {
        "fps": np.float64(30.0),
        "root_pos": pos.astype(">f8"),
        "root_rot": _xyzw(quat).astype(np.float32),
        "dof_pos": np.asfortranarray(joints),
        "link_body_list": ["pelvis"],
        "local_body_pos": np.zeros((0, 3)),
    }
    path = tmp_path / "m.pkl"
    path.write_bytes(pickle.dumps(data, protocol=protocol))
    clip = import_file(path, "gmr")
    _assert_matches(clip, pos[::3], quat[::3], joints[::3], every=5, atol=1e-6)  # float32 quaternions


# ---------------------------------------------------------------------------------------------- unitree csv
def _csv_file(tmp_path, rows, name="m.csv"):
    path = tmp_path / name
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    return path


def test_unitree_csv(tmp_path):
    pos, quat, joints = _truth(30.0, 31)
    rows = [[repr(float(v)) for v in r] for r in np.concatenate([pos, _xyzw(quat), joints], axis=1)]
    clip = import_file(_csv_file(tmp_path, rows), "unitree_csv", ClipMeta(category="locomotion"))
    assert clip.fps == 50.0 and clip.num_frames == 51
    _assert_matches(clip, pos[::3], quat[::3], joints[::3], every=5, atol=1e-12)


# ---------------------------------------------------------------------------------------------- errors
def _csv_rows(frames=4):
    pos, quat, joints = _truth(30.0, frames)
    return np.concatenate([pos, _xyzw(quat), joints], axis=1)


def _bm_file(tmp_path, **over):
    pos, quat, joints = _truth(50.0, 6)
    data = {
        "fps": 50.0,
        "joint_pos": joints,
        "body_pos_w": np.tile(pos[:, None], (1, 30, 1)),
        "body_quat_w": np.tile(quat[:, None], (1, 30, 1)),
        "joint_names": np.array(g1.JOINT_NAMES),
    }
    data.update(over)
    path = tmp_path / "bm.npz"
    np.savez(path, **{k: v for k, v in data.items() if v is not None})
    return path


ERRORS = {
    "gmr wrong joint count": (lambda p: _gmr_file(p, dof_pos=np.zeros((31, 23)))[0], "gmr", "dof_pos", "29"),
    "gmr non-unit quat": (
        lambda p: _gmr_file(p, root_rot=np.tile([0, 0, 0, 0.5], (31, 1)))[0],
        "gmr",
        "root_rot",
        "unit",
    ),
    "gmr fps zero": (lambda p: _gmr_file(p, fps=0)[0], "gmr", "fps", "> 0"),
    "gmr nan": (lambda p: _gmr_file(p, root_pos=np.full((31, 3), np.nan))[0], "gmr", "root_pos", "finite"),
    "gmr missing field": (lambda p: _gmr_file(p, drop=("dof_pos",))[0], "gmr", "dof_pos", "missing"),
    "gmr length mismatch": (
        lambda p: _gmr_file(p, dof_pos=np.zeros((30, 29)))[0],
        "gmr",
        "root_pos,root_rot,dof_pos",
        "same number",
    ),
    "csv nan": (
        lambda p: _csv_file(p, np.where(np.eye(4, 36) > 0, np.nan, _csv_rows())),
        "unitree_csv",
        "<values>",
        "finite",
    ),
    "csv columns": (lambda p: _csv_file(p, _csv_rows()[:, :35]), "unitree_csv", "<columns>", "36"),
    "csv header": (lambda p: _csv_file(p, [["x"] * 36] + _csv_rows().tolist()), "unitree_csv", "<values>", "header"),
    "csv quat": (
        lambda p: _csv_file(p, _csv_rows() * np.r_[1, 1, 1, 2, 2, 2, 2, np.ones(29)]),
        "unitree_csv",
        "columns 3:7 (quat xyzw)",
        "stored xyzw",
    ),
    "bm missing joint_pos": (lambda p: _bm_file(p, joint_pos=None), "beyondmimic", "joint_pos", "missing"),
    "bm wrong joint names": (
        lambda p: _bm_file(p, joint_names=np.array([f"j{i}" for i in range(29)])),
        "beyondmimic",
        "joint_names",
        "permutation",
    ),
    "bm joint count": (lambda p: _bm_file(p, joint_pos=np.zeros((6, 30))), "beyondmimic", "joint_pos", "29"),
    "bm fps negative": (lambda p: _bm_file(p, fps=-50.0), "beyondmimic", "fps", "> 0"),
    "bm no pelvis": (
        lambda p: _bm_file(p, body_names=np.array([f"b{i}" for i in range(30)])),
        "beyondmimic",
        "body_names",
        "pelvis",
    ),
    "bm body quat": (lambda p: _bm_file(p, body_quat_w=np.ones((6, 30, 4))), "beyondmimic", "body_quat_w", "unit"),
    "omni columns": (
        lambda p: (np.savez(p / "o.npz", qpos=np.zeros((5, 40)), fps=50), p / "o.npz")[1],
        "omniretarget",
        "qpos",
        "36 + 7",
    ),
    "not a file": (lambda p: p / "absent.npz", "beyondmimic", "<file>", "existing"),
}


@pytest.mark.parametrize("case", list(ERRORS))
def test_import_errors_name_file_and_field(tmp_path, case):
    make, fmt, field, expected = ERRORS[case]
    path = make(tmp_path)
    with pytest.raises(MotionFormatError) as e:
        import_file(path, fmt)
    assert e.value.field == field, str(e.value)
    assert str(path) in str(e.value) and expected in str(e.value)


# ---------------------------------------------------------------------------------------------- directories, CLI
def test_directory_import_reports_bad_files_and_converts_rest(tmp_path, capsys):
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    _gmr_file(src, "a.pkl")
    _gmr_file(src / "sub", "b.pkl")
    bad, _ = _gmr_file(src, "bad.pkl", fps=-1)
    (src / "notes.txt").write_text("ignored")
    written, failed = import_path(src, tmp_path / "out", "gmr", ClipMeta(category="locomotion"), progress=False)
    assert sorted(p.relative_to(tmp_path / "out").as_posix() for p in written) == ["a.npz", "sub/b.npz"]
    assert list(failed) == [bad] and "fps" in failed[bad]
    assert MotionClip.load(tmp_path / "out" / "sub" / "b.npz").name == "b"

    rc = import_main(
        ["--format", "gmr", str(src), str(tmp_path / "cli"), "--category", "scene", "--scene-id", "room_001"]
    )
    out = capsys.readouterr()
    assert rc == 1 and "FAILED" in out.err and "bad.pkl" in out.err and "converted 2" in out.out
    clip = MotionClip.load(tmp_path / "cli" / "a.npz")
    assert clip.category == "scene" and clip.scene_id == "room_001" and clip.source == "gmr"


def test_cli_single_file(tmp_path):
    path, (pos, quat, joints) = _gmr_file(tmp_path)
    assert import_main(["--format", "gmr", str(path), str(tmp_path / "o.npz"), "--license", "CC-BY-4.0"]) == 0
    clip = MotionClip.load(tmp_path / "o.npz")
    assert clip.license == "CC-BY-4.0"
    _assert_matches(clip, pos[::3], quat[::3], joints[::3], every=5, atol=1e-6)
