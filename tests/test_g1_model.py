"""The G1 MJCF: names, order, gains and compile paths."""

import json

import mujoco
import numpy as np
import pytest
import trimesh

from chip.robot import g1
from chip.sim import WorldConfig, build_world


def test_29_actuators_in_unitree_order():
    m = g1.load_model()
    assert m.nu == 29
    joints = [m.joint(m.actuator_trnid[a, 0]).name for a in range(m.nu)]
    assert tuple(joints) == g1.JOINT_NAMES
    assert tuple(m.body(i).name for i in range(1, m.nbody)) == g1.BODY_NAMES
    assert len(g1.TRACKING_BODIES) == 14 and set(g1.TRACKING_BODIES) <= set(g1.BODY_NAMES)


def test_pd_gains_follow_armature_rule():
    m = g1.load_model()
    w, zeta = 2 * np.pi * 10.0, 2.0
    arm = m.dof_armature[6:]
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], arm * w**2, rtol=1e-5)
    np.testing.assert_allclose(-m.actuator_biasprm[:, 2], 2 * zeta * arm * w, rtol=1e-5)
    # knee: 7520-22 motor, 139 N m
    knee = g1.JOINT_NAMES.index("left_knee_joint")
    assert m.actuator_forcerange[knee, 1] == pytest.approx(139.0)
    np.testing.assert_allclose(m.actuator_forcerange[:, 1], g1.EFFORT_LIMIT)


def test_stand_keyframe_rests_feet_on_floor():
    world = build_world(WorldConfig())
    m, d = world.model, mujoco.MjData(world.model)
    d.qpos[:7] = [*g1.STAND_ROOT_POS, *g1.STAND_ROOT_QUAT]
    d.qpos[world.robot_joint_qpos_adr] = g1.DEFAULT_JOINT_POS
    mujoco.mj_forward(m, d)
    feet = [i for i in range(m.ngeom) if "foot" in (m.geom(i).name or "")]
    bottoms = [d.geom_xpos[i][2] - m.geom_size[i][0] for i in feet]
    assert -0.005 < min(bottoms) < 0.01


def test_compiles_with_visual_meshes(tmp_path, monkeypatch):
    # A stand-in mesh cache (one small box mesh per body) exercises the optional visual-mesh path.
    trimesh.creation.box(extents=[0.05, 0.05, 0.05]).export(tmp_path / "part.stl")
    entries = [{"body": b, "mesh": "part", "file": "part.stl"} for b in g1.BODY_NAMES]
    (tmp_path / "visuals.json").write_text(json.dumps(entries))
    monkeypatch.setenv(g1.MESH_CACHE_ENV, str(tmp_path))
    plain = build_world(WorldConfig()).model
    meshed = build_world(WorldConfig(visual_meshes=True)).model
    assert meshed.nmesh == 1 and meshed.ngeom == plain.ngeom + len(g1.BODY_NAMES)
    visual = meshed.geom_type == mujoco.mjtGeom.mjGEOM_MESH
    assert (meshed.geom_contype[visual] == 0).all() and (meshed.geom_conaffinity[visual] == 0).all()
    assert meshed.nu == plain.nu == 29


def test_missing_mesh_cache_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv(g1.MESH_CACHE_ENV, str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="fetch_g1_meshes"):
        build_world(WorldConfig(visual_meshes=True))


def test_unknown_names_raise():
    with pytest.raises(KeyError, match="left_knee_joint"):
        g1.joint_indices(["left_kneee_joint"])
    with pytest.raises(KeyError, match="pelvis"):
        g1.body_indices(["pelviss"])
