"""C MuJoCo backend (``MujocoSimulator``) against MuJoCo-Warp (the reference) and against C MuJoCo itself.

The shared contract tests run on both backends in ``test_sim.py``; these cover what only this backend has.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from chip.robot import g1
from chip.sim import MujocoSimulator, WarpSimulator, make_simulator, resolve_backend
from chip.sim.base import SimulatorBase
from chip.sim.builder import CAT_OBJECT, CAT_SCENE

STAND = torch.as_tensor(g1.DEFAULT_JOINT_POS).float()


@pytest.fixture(scope="module")
def mj3(test_world):
    return MujocoSimulator(test_world, num_worlds=3)


def _three_worlds(sim, targets: torch.Tensor) -> None:
    """World 0 on a 0.3 m platform, world 1 with the test box at its shins, world 2 on the bare floor."""
    n = sim.num_worlds
    sim.set_active_objects(None, torch.tensor([[False], [True], [False]]))
    sim.set_scene(None, torch.zeros(n, 0, 3), torch.zeros(n, 0, 3), torch.zeros(n, 0))
    sim.set_scene(
        torch.tensor([0]),
        torch.tensor([[[0.0, 0.0, 0.15]]]),
        torch.tensor([[[0.4, 0.4, 0.15]]]),
        torch.zeros(1, 1),
    )
    sim.reset(
        None,
        root_pos=torch.tensor([[0.0, 0.0, 1.057], [0.0, 0.0, 0.757], [0.0, 0.0, 0.757]]),
        joint_pos=STAND.repeat(n, 1),
    )
    sim.reset(
        torch.tensor([1]),
        joint_pos=STAND[None],
        object_pos=torch.tensor([[[0.26, 0.0, 0.2]]]),
        object_quat=torch.tensor([[[1.0, 0.0, 0.0, 0.0]]]),
    )
    sim.ctrl[:] = targets


def test_same_state_same_controls_match_warp(sim3, mj3):
    """10 control steps from one state: float32 (warp) vs float64 (C) rounding only. Measured on 2 cores:
    qpos/body positions within 1.5e-6, per-category force sums within 0.1 N; tolerances leave ~50x margin."""
    rng = np.random.default_rng(0)
    targets = torch.as_tensor(g1.DEFAULT_JOINT_POS + 0.1 * rng.standard_normal((3, 29))).float()
    for sim in (sim3, mj3):
        _three_worlds(sim, targets)
    saw = torch.zeros(4, dtype=torch.bool)
    for _ in range(10):
        sim3.step()
        mj3.step()
        torch.testing.assert_close(mj3.qpos, sim3.qpos, atol=1e-4, rtol=0)
        torch.testing.assert_close(mj3.body_pos_w, sim3.body_pos_w, atol=1e-4, rtol=0)
        torch.testing.assert_close(mj3.body_quat_w, sim3.body_quat_w, atol=1e-4, rtol=0)
        torch.testing.assert_close(mj3.body_lin_vel_w, sim3.body_lin_vel_w, atol=1e-3, rtol=0)
        torch.testing.assert_close(mj3.contact_forces.sum(1), sim3.contact_forces.sum(1), atol=1.0, rtol=1e-3)
        saw |= sim3.contact_forces.sum((0, 1)) > 1.0
    assert saw[[0, CAT_SCENE, CAT_OBJECT]].all()  # floor, platform and box contacts were all compared


def test_contact_forces_equal_mj_contact_force_by_category(mj3, test_world):
    """The sensor-based split = each contact's mj_contactForce, summed per robot body and category by hand."""
    rng = np.random.default_rng(1)
    _three_worlds(mj3, torch.as_tensor(g1.DEFAULT_JOINT_POS + 0.1 * rng.standard_normal((3, 29))).float())
    mj3.step()
    mj3.batch.forward()  # one forward at the current state: its sensors vs its contacts
    got = np.zeros((3, 30, 4))
    mj3._accumulate_contacts(got)
    w = test_world
    for i in range(3):
        m, d = mj3.batch.get_model(i), mj3.batch.get_data(i)
        mujoco.mj_forward(m, d)
        want = np.zeros((30, 4, 3))
        for c in range(d.ncon):
            f6 = np.zeros(6)
            mujoco.mj_contactForce(m, d, c, f6)
            f = d.contact[c].frame.reshape(3, 3).T @ f6[:3]  # world frame, force of geom[0] on geom[1]
            g0, g1_ = d.contact[c].geom
            if w.geom_robot_body[g1_] >= 0:
                want[w.geom_robot_body[g1_], w.geom_category[g0]] += f
            if w.geom_robot_body[g0] >= 0:
                want[w.geom_robot_body[g0], w.geom_category[g1_]] -= f
        np.testing.assert_allclose(got[i], np.linalg.norm(want, axis=-1), atol=1e-6, rtol=1e-9)
        assert d.ncon > 0


def test_parked_objects_stay_pinned(mj3, test_world):
    mj3.set_active_objects(None, torch.zeros(3, 1, dtype=torch.bool))
    mj3.reset(None)
    for _ in range(5):
        mj3.step()
    park = torch.as_tensor(test_world.object_park_pose(), dtype=torch.float32)
    a = int(test_world.object_qpos_adr[0])
    torch.testing.assert_close(mj3.qpos[:, a : a + 7], park[0].expand(3, -1), atol=1e-6, rtol=0)
    torch.testing.assert_close(mj3.object_pos_w[:, 0], park[0, :3].expand(3, -1), atol=1e-6, rtol=0)


def test_unchanged_state_keeps_float64_precision(mj3):
    """Between steps only what the caller writes goes through float32: the rest stays in the float64 rows."""
    mj3.reset(None)
    mj3.ctrl[:] = STAND + 0.1
    mj3.step()
    rows = mj3.batch.qpos.copy()
    assert not np.array_equal(rows, rows.astype(np.float32))  # the rows hold more than float32
    mj3.qvel[2, 8] = 0.5  # one element written by the caller
    mj3._push()
    np.testing.assert_array_equal(mj3.batch.qpos, rows)
    assert mj3.batch.qvel[2, 8] == 0.5


def test_solver_iteration_limit_is_counted(test_world):
    spec = test_world.spec.copy()
    spec.option.iterations = 1
    world = dataclasses.replace(test_world, spec=spec, model=spec.compile())
    sim = MujocoSimulator(world, num_worlds=3, torch_threads=None)
    root = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 0.757], [0.0, 0.0, 0.757]])  # world 0 in the air: no contacts
    sim.reset(None, root_pos=root, joint_pos=STAND.repeat(3, 1))
    for _ in range(2):
        sim.step()
    assert sim.solver_limit_counts == {"solver_iterations": 4, "linesearch_iterations": 0}
    assert not sim.bad_worlds.any()


def test_full_contact_arena_is_a_failure_of_that_world_only(mj3):
    mj3.reset(None)
    mj3.step()
    before = mj3.failure_counts
    mj3.batch.warning[1, int(mujoco.mjtWarning.mjWARN_CONTACTFULL), 1] += (
        1  # what MuJoCo records when it drops contacts
    )
    mj3._handle_failures()
    assert mj3.bad_worlds.tolist() == [False, True, False]
    assert mj3.failure_counts["contact_overflow"] == before["contact_overflow"] + 1
    mj3.step()
    assert not mj3.bad_worlds.any()


def test_backend_selection(test_world):
    assert resolve_backend("auto", "cpu")[0] == "mujoco"
    assert resolve_backend("auto", "cuda:0")[0] == "warp"
    assert resolve_backend("warp", "cpu")[0] == "warp"
    with pytest.raises(ValueError, match="sim_backend must be one of"):
        resolve_backend("physx", "cpu")
    with pytest.raises(ValueError, match="CPU only"):
        resolve_backend("mujoco", "cuda")
    with pytest.raises(ValueError, match="device must be 'cpu'"):
        MujocoSimulator(test_world, num_worlds=1, device="cuda")
    sim = make_simulator(test_world, 2, device="cpu", backend="auto", torch_threads=None)
    assert isinstance(sim, MujocoSimulator) and isinstance(sim, SimulatorBase)  # the same contract
    assert isinstance(make_simulator(test_world, 1, device="cpu", backend="warp"), WarpSimulator)


def test_backends_are_siblings_over_one_base(test_world):
    """Both backends are ``SimulatorBase`` subclasses, neither inherits the other; the base's checks, view
    guard, heightmap grid and state tables are what each of them runs."""
    assert issubclass(WarpSimulator, SimulatorBase) and issubclass(MujocoSimulator, SimulatorBase)
    assert not issubclass(MujocoSimulator, WarpSimulator) and not issubclass(WarpSimulator, MujocoSimulator)
    sims = [
        WarpSimulator(test_world, 2, device="cpu", heightmap_size=4, heightmap_extent=0.8),
        MujocoSimulator(test_world, 2, heightmap_size=4, heightmap_extent=0.8),
    ]
    for sim in sims:
        np.testing.assert_allclose(sim.heightmap_grid[:4, 0], -0.3)  # cell centres (i + 0.5)·0.2 - 0.4
        np.testing.assert_allclose(sim.heightmap_grid[:4, 1], [-0.3, -0.1, 0.1, 0.3])
        assert sim.home_qpos.shape == (test_world.model.nq,) and sim.bad_worlds.shape == (2,)
        with pytest.raises(AttributeError, match=r"WarpSimulator.qpos is a fixed buffer"):
            sim.qpos = torch.zeros_like(sim.qpos)
        torch.testing.assert_close(sim.joint_pos, STAND.expand(2, -1))  # the base's reset: the home state
    for cls in (WarpSimulator, MujocoSimulator):
        with pytest.raises(ValueError, match="num_worlds must be >= 1"):
            cls(test_world, 0, device="cpu")
        with pytest.raises(ValueError, match="decimation must be >= 1"):
            cls(test_world, 1, device="cpu", decimation=0)


@pytest.mark.parametrize("backend", ["warp", "mujoco"])
def test_finite_runaway_world_is_a_runaway_failure_of_that_world_only(test_world, backend):
    """The base's state check: |qvel| > 1e3 with a finite state is a runaway (not non-finite) failure."""
    sim = make_simulator(test_world, 2, device="cpu", backend=backend)
    sim.ctrl[:] = STAND
    sim.qvel[0, 0] = 5e3  # m/s along x: finite, far beyond any motion
    sim.step()
    assert sim.bad_worlds.tolist() == [True, False]
    counts = sim.failure_counts
    assert counts["runaway"] == 1 and counts["nonfinite"] == 0
    assert float(sim.qvel[0].abs().max()) == 0.0  # sent home


def test_the_c_mujoco_backend_never_loads_warp(test_world):
    """``chip.sim`` resolves its backends lazily: a C-MuJoCo simulator steps without importing warp."""
    import subprocess
    import sys

    code = (
        "import sys; from chip.sim import WorldConfig, build_world, make_simulator; "
        "sim = make_simulator(build_world(WorldConfig()), 2, backend='mujoco'); sim.step(); "
        "assert type(sim).__name__ == 'MujocoSimulator'; "
        "print(sorted(m for m in sys.modules if m == 'warp' or m.startswith('mujoco_warp')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
