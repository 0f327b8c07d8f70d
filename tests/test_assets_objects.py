"""Object assets: registry, primitives (analytic SDF / sampling), MjSpec composition, resting on a floor."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from chip import ASSETS_DIR
from chip.assets import objects
from chip.assets.objects import OBJECT_ASSETS, get_object, register_object
from chip.assets.primitives import Primitive, sample_surface, sdf, union_sdf

IDS = ("trashcan", "plasticbox", "largetable", "woodchair", "box")


def _world_with(asset, z0: float, visual: bool = False):
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.005
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1])
    body = spec.worldbody.add_body(name="obj", pos=[0, 0, z0])
    body.add_freejoint()
    asset.add_to_body(spec, body, "o_", visual=visual)
    return spec.compile()


def test_registry_has_the_five_assets_and_typos_list_valid_ids():
    assert set(IDS) <= set(OBJECT_ASSETS)
    with pytest.raises(KeyError, match="valid ids.*largetable"):
        get_object("large_table")


@pytest.mark.parametrize("asset_id", IDS)
def test_object_rests_on_floor_for_one_second(asset_id):
    asset = get_object(asset_id)
    model = _world_with(asset, asset.rest_height + 0.001)
    data = mujoco.MjData(model)
    assert model.body("obj").mass == pytest.approx(asset.mass, rel=1e-6)
    mujoco.mj_forward(model, data)
    p0 = data.qpos[:3].copy()
    for _ in range(200):  # 1 s
        mujoco.mj_step(model, data)
    assert np.linalg.norm(data.qpos[:3] - p0) < 0.01
    assert abs(data.qpos[3]) > np.cos(0.05 / 2)  # tilted less than 0.05 rad


def test_rest_height_and_size_match_hand_values():
    assert get_object("box").rest_height == pytest.approx(0.2)
    assert np.allclose(get_object("largetable").size, [1.2, 0.7, 0.75])
    assert get_object("largetable").rest_height == pytest.approx(0.375)
    assert get_object("trashcan").rest_height == pytest.approx(0.275)
    table = get_object("largetable").primitives
    assert table[0].pos[2] + table[0].size[2] == pytest.approx(0.375)  # top slab reaches the bbox top
    assert len(table) == 5  # top + 4 legs


@pytest.mark.parametrize("asset_id", IDS)
def test_surface_points_lie_on_primitive_surfaces(asset_id):
    asset = get_object(asset_id)
    pts = asset.surface_points(2000, seed=3)
    assert pts.shape == (2000, 3)
    per_prim = np.stack([sdf(p, pts) for p in asset.primitives])  # (P, N)
    assert np.abs(per_prim).min(axis=0).max() < 1e-9  # on some primitive's surface
    assert per_prim.min(axis=0).min() > -1e-6  # never inside another primitive
    assert np.allclose(asset.surface_points(50, seed=3), asset.surface_points(50, seed=3))


def test_box_sdf_and_face_sampling_against_hand_computation():
    box = Primitive("box", (0.5, 1.0, 1.5))
    pts = np.array([[2.0, 0, 0], [0, 0, 0], [0.5, 1.0, 1.5], [1.5, 2.0, 1.5]])
    assert np.allclose(sdf(box, pts), [1.5, -0.5, 0.0, np.sqrt(2.0)])
    s = sample_surface((box,), 60000, seed=0)
    on_face = np.isclose(np.abs(s), [0.5, 1.0, 1.5])  # (N, 3): which face pair
    assert on_face.any(axis=1).all()
    areas = np.array([1.0 * 1.5, 0.5 * 1.5, 0.5 * 1.0])  # face-pair areas (up to a common factor)
    assert np.allclose(on_face.mean(axis=0), areas / areas.sum(), atol=0.01)


def test_cylinder_and_capsule_sdf_hand_values():
    cyl = Primitive("cylinder", (0.2, 0.5), pos=(1.0, 0.0, 0.0))
    assert np.allclose(sdf(cyl, np.array([[1.0, 0.5, 0.0], [1.0, 0.0, 0.8], [1.0, 0.0, 0.0]])), [0.3, 0.3, -0.2])
    cap = Primitive("capsule", (0.1, 0.3), quat=(np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0))  # axis -> -y
    assert np.allclose(sdf(cap, np.array([[0.0, 0.6, 0.0], [0.5, 0.0, 0.0]])), [0.2, 0.4])
    pts = sample_surface((cyl, cap), 500, seed=1)
    assert np.abs(union_sdf((cyl, cap), pts)).max() < 1e-9


def test_bad_primitive_raises_clear_error():
    with pytest.raises(ValueError, match="Primitive.size for box"):
        Primitive("box", (0.1, 0.2))
    with pytest.raises(ValueError, match="Primitive.kind"):
        Primitive("sphere", (0.1,))


def test_visual_mesh_geoms_do_not_collide_and_carry_no_mass():
    asset = get_object("woodchair")
    assert asset.visual_mesh() is not None
    model = _world_with(asset, 1.0, visual=True)
    mesh_geoms = [i for i in range(model.ngeom) if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_MESH]
    assert len(mesh_geoms) == 1
    g = mesh_geoms[0]
    assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0 and model.geom_group[g] == 2
    assert model.body("obj").mass == pytest.approx(asset.mass, rel=1e-6)
    verts, _ = asset.visual_mesh()
    assert np.allclose(verts.max(0) - verts.min(0), asset.size, atol=2e-3)  # mesh resized to the bbox


def test_committed_meshes_are_small_and_licensed():
    files = list((ASSETS_DIR / "objects").rglob("*"))
    assert sum(f.stat().st_size for f in files if f.is_file()) < 3 * 2**20
    for asset_id in IDS:
        assert (ASSETS_DIR / "objects" / asset_id / "LICENSE.txt").read_text().startswith("visual.obj")
        assert get_object(asset_id).license in ("CC0-1.0", "CC-BY-3.0")


def test_register_user_mesh_in_centimetres_y_up(tmp_path):
    import trimesh

    mesh = trimesh.creation.box(extents=[40.0, 20.0, 10.0])  # cm; y is "up" in the file
    path = tmp_path / "crate.obj"
    mesh.export(path)
    asset = register_object("test_crate", path, mass=2.0, unit_scale=0.01, up="y")
    try:
        assert np.allclose(asset.size, [0.4, 0.1, 0.2])  # y-up -> z-up: old z becomes y
        assert asset.rest_height == pytest.approx(0.1)
        model = _world_with(asset, asset.rest_height + 0.001, visual=True)
        assert model.body("obj").mass == pytest.approx(2.0)
        with pytest.raises(KeyError, match="already registered"):
            register_object("test_crate", path, mass=2.0)
    finally:
        objects.OBJECT_ASSETS.pop("test_crate", None)
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        register_object("nope", tmp_path / "missing.obj", mass=1.0)
