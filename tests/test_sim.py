"""The sim layer against independent references: C MuJoCo, analytic heights, hand-built states.

Every test runs on both backends: ``sim3`` is the session's warp sim or a 3-world C MuJoCo sim of the same world.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from chip.robot import g1
from chip.sim import MujocoSimulator, WarpSimulator
from chip.sim.builder import CAT_FLOOR, CAT_OBJECT, CAT_SCENE
from chip.utils.rotations import quat_apply

FEET = [g1.BODY_NAMES.index(b) for b in g1.FOOT_BODIES]


@pytest.fixture(scope="module")
def mujoco_sim3(test_world):
    return MujocoSimulator(test_world, num_worlds=3)


@pytest.fixture(params=["warp", "mujoco"])
def sim3(request, sim3):  # overrides conftest's warp sim3 in this module: each test runs on both backends
    return sim3 if request.param == "warp" else request.getfixturevalue("mujoco_sim3")


def _stand(sim: WarpSimulator, z: float = 0.757) -> None:
    n = sim.num_worlds
    sim.set_active_objects(None, torch.zeros(n, sim.world.num_objects, dtype=torch.bool))
    sim.set_scene(None, torch.zeros(n, 0, 3), torch.zeros(n, 0, 3), torch.zeros(n, 0))
    root = torch.tensor([0.0, 0.0, z]).repeat(n, 1)
    sim.reset(None, root_pos=root, joint_pos=torch.as_tensor(g1.DEFAULT_JOINT_POS).float().repeat(n, 1))
    sim.ctrl[:] = torch.as_tensor(g1.DEFAULT_JOINT_POS).float()


def test_mjwarp_matches_c_mujoco(sim3):
    _stand(sim3)
    rng = np.random.default_rng(0)
    targets = g1.DEFAULT_JOINT_POS + 0.1 * rng.standard_normal(29)
    sim3.ctrl[:] = torch.as_tensor(targets).float()
    q0 = sim3.qpos[0].double().numpy().copy()
    m = sim3.world.model
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    d.ctrl[:] = targets
    for _ in range(3):
        sim3.step()
        for _ in range(sim3.decimation):
            mujoco.mj_step(m, d)
    robot = slice(0, 7 + 29)  # parked objects are pinned by the sim, so compare the robot
    np.testing.assert_allclose(sim3.qpos[0, robot].double().numpy(), d.qpos[robot], atol=2e-3)
    np.testing.assert_allclose(sim3.qpos[2].numpy(), sim3.qpos[0].numpy(), atol=1e-6)  # same input, same output
    # derived views agree with C MuJoCo's kinematics of the same qpos
    mujoco.mj_forward(m, d)
    sim3.reset(
        None,
        root_pos=torch.as_tensor(d.qpos[:3]).float().repeat(3, 1),
        root_quat=torch.as_tensor(d.qpos[3:7]).float().repeat(3, 1),
        joint_pos=torch.as_tensor(d.qpos[sim3.world.robot_joint_qpos_adr]).float().repeat(3, 1),
    )
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(sim3.body_pos_w[0].numpy(), d.xpos[sim3.world.robot_body_ids], atol=1e-5)
    np.testing.assert_allclose(sim3.body_quat_w[0].numpy(), d.xquat[sim3.world.robot_body_ids], atol=1e-5)


def test_body_velocity_matches_c_mujoco(sim3):
    _stand(sim3)
    n = 3
    lin, ang = torch.tensor([[0.3, -0.2, 0.1]]), torch.tensor([[0.2, 0.5, -0.4]])
    jv = torch.full((1, 29), 0.3)
    sim3.reset(
        None,
        root_pos=torch.tensor([[0.0, 0.0, 1.5]]).repeat(n, 1),
        root_lin_vel=lin.repeat(n, 1),
        root_ang_vel=ang.repeat(n, 1),
        joint_vel=jv.repeat(n, 1),
    )
    torch.testing.assert_close(sim3.root_ang_vel_w[0], ang[0], atol=1e-5, rtol=0)
    m = sim3.world.model
    d = mujoco.MjData(m)
    d.qpos[:] = sim3.qpos[0].double().numpy()
    d.qvel[:] = sim3.qvel[0].double().numpy()
    mujoco.mj_forward(m, d)
    res = np.zeros(6)
    for i, b in enumerate(sim3.world.robot_body_ids):
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, b, res, 0)  # world frame, body origin
        np.testing.assert_allclose(sim3.body_ang_vel_w[0, i].numpy(), res[:3], atol=1e-4)
        np.testing.assert_allclose(sim3.body_lin_vel_w[0, i].numpy(), res[3:], atol=1e-4)


def test_masked_reset_changes_only_masked_worlds(sim3):
    _stand(sim3)
    sim3.step()
    before = sim3.qpos.clone(), sim3.qvel.clone()
    root = torch.tensor([[1.0, 2.0, 0.9]])
    quat = torch.tensor([[math.cos(0.3), 0.0, 0.0, math.sin(0.3)]])
    jp = torch.linspace(-0.2, 0.2, 29)[None]
    jv = torch.linspace(-1.0, 1.0, 29)[None]
    obj_pos, obj_quat = torch.tensor([[[1.5, 2.0, 0.2]]]), torch.tensor([[[1.0, 0.0, 0.0, 0.0]]])
    sim3.set_active_objects(torch.tensor([1]), torch.tensor([[True]]))
    sim3.reset(
        torch.tensor([False, True, False]),
        root_pos=root,
        root_quat=quat,
        joint_pos=jp,
        joint_vel=jv,
        object_pos=obj_pos,
        object_quat=obj_quat,
    )
    for w in (0, 2):
        assert torch.equal(sim3.qpos[w], before[0][w]) and torch.equal(sim3.qvel[w], before[1][w])
    torch.testing.assert_close(sim3.root_pos[1], root[0], atol=0, rtol=0)
    torch.testing.assert_close(sim3.root_quat[1], quat[0], atol=1e-7, rtol=0)
    torch.testing.assert_close(sim3.joint_pos[1], jp[0], atol=0, rtol=0)
    torch.testing.assert_close(sim3.joint_vel[1], jv[0], atol=0, rtol=0)
    torch.testing.assert_close(sim3.object_pos_w[1, 0], obj_pos[0, 0], atol=1e-6, rtol=0)
    torch.testing.assert_close(sim3.body_pos_w[1, 0], root[0], atol=1e-6, rtol=0)  # kinematics refreshed


def test_worlds_collide_with_their_own_geometry_only(sim3):
    _stand(sim3)
    # world 0: a 0.3 m platform under the robot; world 1: the test box against the robot's shins; world 2: bare
    sim3.set_scene(
        torch.tensor([0]), torch.tensor([[[0.0, 0.0, 0.15]]]), torch.tensor([[[0.4, 0.4, 0.15]]]), torch.zeros(1, 1)
    )
    sim3.set_active_objects(torch.tensor([1]), torch.tensor([[True]]))
    stand = torch.as_tensor(g1.DEFAULT_JOINT_POS).float()[None]
    sim3.reset(torch.tensor([0]), root_pos=torch.tensor([[0.0, 0.0, 1.057]]), joint_pos=stand)
    sim3.reset(
        torch.tensor([1]),
        joint_pos=stand,
        object_pos=torch.tensor([[[0.26, 0.0, 0.2]]]),
        object_quat=torch.tensor([[[1.0, 0.0, 0.0, 0.0]]]),
    )
    for _ in range(3):
        sim3.step()
    f = sim3.contact_forces  # (N, 30, 4)
    assert f[0, FEET, CAT_SCENE].sum() > 50 and f[0, :, CAT_FLOOR].sum() == 0  # stands on its platform
    assert f[1, :, CAT_SCENE].sum() == 0 and f[1, :, CAT_OBJECT].sum() > 0  # touches its box only
    assert f[2, :, CAT_SCENE].sum() == 0 and f[2, :, CAT_OBJECT].sum() == 0
    assert f[2, FEET, CAT_FLOOR].sum() > 50
    assert sim3.root_pos[0, 2] > 0.95 and sim3.root_pos[2, 2] < 0.8  # world 0 really is on the platform


def test_contact_force_zero_in_the_air(sim3):
    _stand(sim3, z=2.0)
    sim3.step()
    assert torch.all(sim3.contact_forces == 0)


def test_resting_body_contact_force_balances_weight(sim3):
    _stand(sim3)
    for _ in range(25):
        sim3.step()
    weight = float(sim3.world.model.body_subtreemass[sim3.world.robot_body_ids[0]] * 9.81)
    total = sim3.contact_forces[0, FEET, CAT_FLOOR].sum()  # per-foot norms, nearly vertical
    assert total == pytest.approx(weight, rel=0.15)


def test_heightmap_reads_box_height(sim3):
    _stand(sim3)
    yaw = 0.7
    sim3.reset(None, root_quat=torch.tensor([[math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]]).repeat(3, 1))
    top = 0.42
    # a box ahead of the robot in its heading frame, covering local x in [0.3, 0.7], y in [-0.5, 0.5]
    centre = quat_apply(sim3.root_quat[:1], torch.tensor([[0.5, 0.0, 0.0]]))[0]
    centre[2] = top / 2
    sim3.set_scene(
        torch.tensor([0]), centre.view(1, 1, 3), torch.tensor([[[0.2, 0.5, top / 2]]]), torch.tensor([[yaw]])
    )
    hm = sim3.heightmap()  # (3, 16, 16), rows = local x, cols = local y
    grid = torch.as_tensor(sim3.heightmap_grid).view(16, 16, 2)
    base_z = sim3.root_pos[0, 2]
    inside = (grid[..., 0] > 0.32) & (grid[..., 0] < 0.68) & (grid[..., 1].abs() < 0.48)
    outside = (grid[..., 0] < 0.28) | (grid[..., 0] > 0.72) | (grid[..., 1].abs() > 0.52)
    torch.testing.assert_close(hm[0][inside], (top - base_z).expand(int(inside.sum())), atol=1e-4, rtol=0)
    torch.testing.assert_close(hm[0][outside], (-base_z).expand(int(outside.sum())), atol=1e-4, rtol=0)
    torch.testing.assert_close(hm[1], -sim3.root_pos[1, 2].expand(16, 16), atol=1e-4, rtol=0)  # no box there


def test_nan_world_is_reset_and_counted_others_bit_identical(sim3):
    _stand(sim3)
    sim3.ctrl[:] = torch.as_tensor(g1.DEFAULT_JOINT_POS + 0.05).float()
    start = sim3.qpos.clone(), sim3.qvel.clone()
    for _ in range(3):
        sim3.step()
    reference = sim3.qpos.clone()
    counts = sim3.failure_counts
    sim3.reset(
        None, root_pos=start[0][:, :3], root_quat=start[0][:, 3:7], joint_pos=start[0][:, sim3._joint_qadr].clone()
    )
    sim3.qvel[1, 8] = float("nan")
    sim3.step()
    assert sim3.bad_worlds.tolist() == [False, True, False]
    assert sim3.failure_counts["nonfinite"] == counts["nonfinite"] + 1
    assert torch.isfinite(sim3.qpos).all() and torch.isfinite(sim3.qvel).all()
    torch.testing.assert_close(sim3.qpos[1], sim3.home_qpos, atol=0, rtol=0)
    for _ in range(2):
        sim3.step()
    assert not sim3.bad_worlds.any()
    assert torch.equal(sim3.qpos[0], reference[0]) and torch.equal(sim3.qpos[2], reference[2])


def test_bad_inputs_raise(sim3):
    with pytest.raises(ValueError, match=r"root_pos must have shape \(2, 3\)"):
        sim3.reset(torch.tensor([0, 1]), root_pos=torch.zeros(3, 3))
    with pytest.raises(TypeError, match="floating-point"):
        sim3.reset(torch.tensor([0]), joint_pos=torch.zeros(1, 29, dtype=torch.long))
    with pytest.raises(ValueError, match=r"joint_pos must have shape \(1, 29\)"):
        sim3.reset(torch.tensor([0]), joint_pos=torch.zeros(1, 28))
    with pytest.raises(IndexError, match="out of range"):
        sim3.reset(torch.tensor([5]))
    with pytest.raises(TypeError, match="integer"):
        sim3.reset(torch.tensor([0.5]))
    with pytest.raises(AttributeError, match="in place"):
        sim3.ctrl = torch.zeros(3, 29)
    with pytest.raises(ValueError, match="active must be a bool tensor"):
        sim3.set_active_objects(torch.tensor([0]), torch.tensor([[1, 0]]))
    with pytest.raises(KeyError, match="testbox"):
        sim3.world.object_index("trashcan")


def test_unknown_device_raises(test_world):
    with pytest.raises(ValueError, match="unknown device"):
        WarpSimulator(test_world, num_worlds=1, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            WarpSimulator(test_world, num_worlds=1, device="cuda")


def test_solver_limits_are_counted_per_world_step_not_printed(sim3):
    if isinstance(sim3, MujocoSimulator):
        pytest.skip("warp's overflow bitmask; the C MuJoCo count is tested in test_sim_backends.py")
    import mujoco_warp as mjw

    from chip.sim.simulator import SOLVER_LIMITS

    assert not int(sim3.m.opt.warn_overflow) & int(sum(SOLVER_LIMITS.values()))  # printing off for these two
    assert int(sim3.m.opt.warn_overflow) & int(mjw.OverflowType.NEFC)  # real overflows still warn
    _stand(sim3)
    sim3.step()
    before = sim3.solver_limit_counts
    # what MJWarp's solver writes when world 1 runs out of iterations and world 2 out of linesearch steps
    sim3._overflow[1] = int(mjw.OverflowType.ITERATIONS)
    sim3._overflow[2] = int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
    sim3._handle_failures()
    after = sim3.solver_limit_counts
    assert after["solver_iterations"] - before["solver_iterations"] == 2
    assert after["linesearch_iterations"] - before["linesearch_iterations"] == 1
    assert not sim3.bad_worlds.any()  # a solver limit is not a failure
    sim3.step()  # the bitmask is per control step: the next (calm) step adds nothing
    assert sim3.solver_limit_counts == after


def test_body_poses_after_step_are_those_of_the_new_state(sim3):
    """xpos/xquat after step() = C MuJoCo's kinematics of the post-step qpos (not of the last substep's start)."""
    _stand(sim3)
    sim3.ctrl[:] = sim3.ctrl + 0.3
    for _ in range(3):
        sim3.step()
    m = sim3.world.model
    d = mujoco.MjData(m)
    d.qpos[:] = sim3.qpos[1].double().numpy()
    mujoco.mj_kinematics(m, d)
    ids = sim3.world.robot_body_ids
    np.testing.assert_allclose(sim3.body_pos_w[1].numpy(), d.xpos[ids], atol=1e-5)
    np.testing.assert_allclose(sim3.body_quat_w[1].numpy(), d.xquat[ids], atol=1e-5)


def test_closed_form_heightmap_equals_ray_casting(sim3):
    """Floor + yawed furniture boxes: the closed-form heightmap (used without objects) = MJWarp's ray casting."""
    _stand(sim3)
    g = torch.Generator().manual_seed(5)
    yaw = torch.tensor([0.3, -1.2, 2.5])
    root = torch.tensor([[0.1, -0.2, 0.757], [1.0, 0.5, 0.757], [-0.4, 0.3, 0.757]])
    sim3.reset(
        None, root_pos=root, root_quat=torch.stack([torch.cos(yaw / 2), 0 * yaw, 0 * yaw, torch.sin(yaw / 2)], -1)
    )
    k = 4
    pos = root[:, None, :2] + 0.8 * (torch.rand(3, k, 2, generator=g) - 0.5)
    half = 0.05 + 0.3 * torch.rand(3, k, 3, generator=g)
    pos = torch.cat((pos, half[..., 2:] + 0.2 * torch.rand(3, k, 1, generator=g)), -1)  # some boxes float (tables)
    sim3.set_scene(None, pos, half, 3.0 * torch.randn(3, k, generator=g))
    sim3._heightmap_from_rays()
    rays = sim3.heights.clone()
    sim3._heightmap_from_boxes()
    boxes = sim3.heights.clone()
    assert float((rays - boxes).abs().max()) < 1e-4
    assert float(rays.max() - rays.min()) > 0.1  # the grids do cover boxes
