"""Batched G1 simulation on C MuJoCo (``mujoco.batch.Batch``): the ``WarpSimulator`` contract for CPU training.

A sibling of the MuJoCo-Warp ``chip.sim.simulator.WarpSimulator`` over ``chip.sim.base.SimulatorBase`` (read its
step contract): the same float32 torch buffers under the same names and shapes, the same
``reset``/``set_active_objects``/``set_scene`` (the base's: they only write those buffers), per-world furniture and
objects, per-category contact forces, the heightmap and failure
handling. What differs is underneath:

* State lives in the batch's float64 rows (``mjSTATE_INTEGRATION``). The public float32 buffers are mirrors:
  before a step, every element the caller changed since the last step is written into the rows (a reset
  writes its worlds' whole rows), so unchanged state keeps its float64 precision; after a step the rows are
  copied back. ``ctrl`` and ``mocap_*`` are inputs and are written every step.
* Substeps run on ``nthread`` threads (default: the CPUs this process may use), one batch call each; the last
  one also computes kinematics at the new state (``mjSTAGE_VEL``), as the warp path does.
* Contact forces by category come from MuJoCo contact sensors added to a copy of the model (net force per
  colliding robot body and partner: the world body, each object, the robot's own subtree with self-collision,
  and all contacts, whose remainder is the furniture's; ``contact_sensor_model``); ``sensordata`` shows only
  the world's own sensors.
* Per-world furniture sizes: ``geom_size``/``geom_rbound``/``geom_aabb`` and the slot bodies' ``bvh_aabb``
  expanded per world in the batch.
* Threads: torch's intra-op threads compete with the batch's for the cores; the backend sets torch to 1.
* Parked objects: held by an anti-gravity ``xfrc_applied`` during the substeps and pinned to their hover
  pose after every substep, so they never move, as with the warp path's per-substep pin.
* Failures are what C MuJoCo reports (its bad-qpos/qvel/qacc/ctrl warnings and resets, full arena; the
  warning texts go to this module's logger at DEBUG, not to stdout) plus the same non-finite/runaway checks;
  there are no fixed per-world contact/constraint buffers, so ``nconmax`` and ``njmax`` are accepted and
  ignored; after a failure the reset worlds' kinematics are recomputed (the warp path leaves them stale). Solver
  limits: only ``solver_iterations`` is observable
  (``solver_niter``); ``linesearch_iterations`` stays 0.
"""

from __future__ import annotations

import logging
import os

import mujoco
import numpy as np
import torch
from mujoco.batch import Batch, SimulationError

from chip.robot import g1
from chip.sim.base import VIEW_NAMES, SimulatorBase
from chip.sim.builder import (
    CAT_FLOOR,
    CAT_OBJECT,
    CAT_SCENE,
    CAT_SELF,
    World,
)

_W = mujoco.mjtWarning
_NONFINITE_WARNINGS = [int(w) for w in (_W.mjWARN_BADQPOS, _W.mjWARN_BADQVEL, _W.mjWARN_BADQACC, _W.mjWARN_BADCTRL)]
_STAGE_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)
_log = logging.getLogger(__name__)


def _route_warnings() -> None:
    """MuJoCo's warnings (a failing world: bad qpos/qvel/qacc, full arena) go to this module's logger at DEBUG
    instead of stdout and ./MUJOCO_LOG.TXT; they are counted in ``failure_counts``. Keeps a handler set by
    the user."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(lambda msg: _log.debug("MuJoCo warning: %s", msg))


def _yaw(q: torch.Tensor) -> torch.Tensor:
    """Heading (rotation about z) of wxyz quaternions (..., 4) -> (...)."""
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def available_cpus() -> int:
    """CPUs this process may run on (the default thread count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def contact_sensor_model(world: World) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray, bool, int]:
    """``world.model`` plus net-contact-force sensors on every colliding robot body.

    Per sensed body, one sensor per partner: the world body (floor), each object, the robot's own subtree
    (with self-collision), and, with furniture slots, one matching *all* the body's contacts, from which the
    furniture's share is the difference (one sensor instead of one per slot: each sensor costs time in every
    substep, ~30 % of a step with 30 bodies x 9 partners). Each sensor reads [found, fx, fy, fz]: the number
    of matched contacts and their world-frame net force (on the partner's side).

    Returns the model, the sensed robot bodies ``(B,)`` (indices into ``g1.BODY_NAMES``: those with a
    colliding geom), the categories of the partners before the all-contacts one ``(P,)`` (sorted), whether
    the all-contacts sensor is last, and the sensordata address of the block ``(B, P [+1], 4)``.
    """
    m = world.model
    colliding = (m.geom_contype | m.geom_conaffinity) > 0
    sensed = np.unique(world.geom_robot_body[colliding & (world.geom_robot_body >= 0)])
    name = lambda b: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b))  # noqa: E731
    body, subtree = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_XBODY
    partners = [(CAT_FLOOR, body, name(0))]  # the world body holds the floor (and only static geoms)
    partners += [(CAT_OBJECT, subtree, name(b)) for b in world.object_body_ids]
    if world.config.self_collision:
        partners.append((CAT_SELF, subtree, name(world.robot_body_ids[0])))
    total = world.num_scene_boxes > 0
    spec = world.spec.copy()
    data = (1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)) | (1 << int(mujoco.mjtConDataField.mjCONDATA_FORCE))
    for b in world.robot_body_ids[sensed]:
        for _, reftype, refname in partners + ([(None, mujoco.mjtObj.mjOBJ_UNKNOWN, None)] if total else []):
            s = spec.add_sensor(type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=body, objname=name(b))
            if refname is not None:
                s.reftype, s.refname = reftype, refname
            s.intprm = [data, 3, 1]  # reduce = netforce, num = 1
    model = spec.compile()
    for field in ("nq", "nv", "nu", "nbody", "ngeom", "nmocap"):
        if getattr(model, field) != getattr(m, field):
            raise RuntimeError(
                f"adding contact sensors changed the model's {field}: {getattr(m, field)} -> {getattr(model, field)}"
            )
    return model, sensed, np.array([c for c, _, _ in partners]), total, int(model.sensor_adr[m.nsensor])


class MujocoSimulator(SimulatorBase):
    """``num_worlds`` copies of a ``World`` on C MuJoCo, stepped on ``nthread`` threads (CPU only).

    Options as ``SimulatorBase``'s (``nconmax``, ``njmax`` and ``use_cuda_graph`` are accepted and unused), plus
    ``nthread``: worker threads, default all available CPUs; ``torch_threads``: torch's intra-op thread count
    to set (process-wide), default 1, None leaves it. Torch's OpenMP workers and the batch's threads compete
    for the same cores: on 2 cores at 64 envs the env ran 700 env steps/s with torch's default 2 threads and
    3600 with 1 (the env's tensors are small); ``scripts/bench_train.py`` records both.
    """

    backend = "mujoco"
    _VIEW_NOTE = "a fixed buffer mirrored into the MuJoCo batch"

    def __init__(
        self,
        world: World,
        num_worlds: int,
        device: str = "cpu",
        nthread: int | None = None,
        torch_threads: int | None = 1,
        **options,
    ) -> None:
        if device != "cpu":
            raise ValueError(
                f"the mujoco sim backend runs on the CPU: device must be 'cpu', got {device!r} "
                "(use backend 'warp' on CUDA)"
            )
        nthread = available_cpus() if nthread is None else nthread
        if nthread < 1:
            raise ValueError(f"nthread must be >= 1, got {nthread}")
        super().__init__(world, num_worlds, device, **options)
        if torch_threads is not None:
            torch.set_num_threads(torch_threads)
        _route_warnings()
        self.nthread = nthread
        if self.track_contacts:
            self.model, self._sensed, self._partner_cat, self._total, self._sensor_adr = contact_sensor_model(world)
        else:
            self.model, self._sensed, self._partner_cat, self._total, self._sensor_adr = (
                world.model,
                np.zeros(0, int),
                np.zeros(0, int),
                False,
                0,
            )
        self._cats = np.unique(self._partner_cat, return_index=True)  # partners are sorted by category
        self.batch = Batch(self.model, num_worlds, nthread=nthread)
        self._init_batch()
        self._init_buffers()
        self._init_state_tensors()
        self._ready = True
        self.reset(None)

    # ------------------------------------------------------------------ setup
    def _init_batch(self) -> None:
        b, w = self.batch, self.world
        # state rows (float64, writable views) and outputs (copied out after every call)
        self._state = {k: b.bind(k) for k in ("qpos", "qvel", "qacc_warmstart", "ctrl", "mocap_pos", "mocap_quat")}
        self._out = {
            k: b.bind(k) for k in ("xpos", "xquat", "cvel", "subtree_com", "sensordata", "qacc", "solver_niter")
        }
        self._xfrc = b.bind("xfrc_applied") if w.num_objects else None
        self._state["ctrl"][:] = g1.DEFAULT_JOINT_POS
        bodies = np.nonzero(self.model.body_mocapid >= 0)[0]
        mocap_body = bodies[np.argsort(self.model.body_mocapid[bodies])]  # (nmocap,) body of each mocap id
        self._state["mocap_pos"][:] = self.model.body_pos[mocap_body]
        self._state["mocap_quat"][:] = self.model.body_quat[mocap_body]
        self._geom = {}
        if w.num_scene_boxes:  # per-world furniture sizes (measured: scripts/bench_sim.py)
            self._geom = {k: b.expand(k) for k in ("geom_size", "geom_rbound", "geom_aabb")}
            # the broadphase also reads each body's bounding volume: a slot body's is its one box geom's aabb
            self._bvh = b.expand("bvh_aabb")  # (N, nbvh, 6)
            self._slot_bvh = self.model.body_bvhadr[self.model.geom_bodyid[w.scene_geom_ids]]  # (K,)
        self._warn_seen = b.warning[:, :, 1].copy()  # (N, mjNWARNING) cumulative counts
        # parked objects: pose, free-joint addresses, anti-gravity weight [N]
        self._park = w.object_park_pose()  # (M, 7)
        self._obj_weight = -self.model.opt.gravity[2] * self.model.body_subtreemass[w.object_body_ids]  # (M,)

    def _init_buffers(self) -> None:
        n, w, s = self.num_worlds, self.world, self._state
        f32 = lambda a: np.zeros(a.shape, np.float32)  # noqa: E731  (outputs: written by the first pull)
        nsd = w.model.nsensordata
        mirrors = {k: np.asarray(v, np.float32).copy() for k, v in s.items()}
        mirrors.update({k: f32(self._out[k]) for k in ("xpos", "xquat", "cvel", "subtree_com", "qacc")})
        mirrors["sensordata"] = np.zeros((n, nsd), np.float32)
        mirrors["contact_forces"] = np.zeros((n, len(g1.BODY_NAMES), 4), np.float32)
        mirrors["heights"] = np.zeros((n, self.heightmap_size, self.heightmap_size), np.float32)
        self._np = mirrors
        for name in VIEW_NAMES:
            object.__setattr__(self, name, torch.from_numpy(mirrors[name]))
        # what the batch rows held when last copied to the mirrors: a mirror element that differs was written
        self._published = {k: mirrors[k].copy() for k in ("qpos", "qvel", "qacc_warmstart")}
        self._full_rows = np.zeros(n, bool)  # worlds whose whole state rows are written next (resets)
        self._geom_np = {k: np.asarray(v, np.float32).copy() for k, v in self._geom.items()}
        self._geom_pub = {k: v.copy() for k, v in self._geom_np.items()}
        if w.num_scene_boxes:
            self._geom_size = torch.from_numpy(self._geom_np["geom_size"])  # (N, ngeom, 3)
            self._geom_rbound = torch.from_numpy(self._geom_np["geom_rbound"])  # (N, ngeom)
            self._geom_aabb = torch.from_numpy(self._geom_np["geom_aabb"]).view(n, -1, 2, 3)  # (N, ngeom, 2, 3)
        m = max(w.num_objects, 1)
        self._parked_t = torch.ones(n, m, dtype=torch.int32)
        self._limit_hit = np.zeros(n, bool)
        self._box_mocap = torch.as_tensor(w.scene_mocap_ids)  # (K,)
        self._box_geom = torch.as_tensor(w.scene_geom_ids)  # (K,)

    # ------------------------------------------------------------------ mirrors <-> batch rows
    def _push(self) -> np.ndarray:
        """Write the caller's changes into the batch; return the worlds whose state or model changed (N,) bool."""
        rows = self._full_rows.copy()
        for k, pub in self._published.items():
            mirror, dst = self._np[k], self._state[k]
            if rows.any():
                dst[rows] = mirror[rows]
            changed = mirror != pub  # NaN != NaN: a written NaN is always pushed
            changed[rows] = False
            if changed.any():
                dst[changed] = mirror[changed]
                rows |= changed.any(1)
            pub[:] = mirror
        self._full_rows[:] = False
        for k in ("ctrl", "mocap_pos", "mocap_quat"):  # inputs only: no precision to keep
            np.copyto(self._state[k], self._np[k])
        for k, mirror in self._geom_np.items():
            changed = (mirror != self._geom_pub[k]).reshape(self.num_worlds, -1).any(1)
            if changed.any():
                self._geom[k][changed] = mirror[changed]
                self._geom_pub[k][changed] = mirror[changed]
                rows |= changed
                if k == "geom_aabb":
                    ids = np.nonzero(changed)[0]
                    self._bvh[np.ix_(ids, self._slot_bvh)] = mirror[np.ix_(ids, self.world.scene_geom_ids)]
        if self.world.num_objects:
            parked = self._parked_t.numpy()[:, : self.world.num_objects].astype(bool)  # (N, M)
            self._xfrc[:, self.world.object_body_ids, 2] = parked * self._obj_weight
            self._pin(parked)
        return rows

    def _pin(self, parked: np.ndarray) -> None:
        """Hold parked objects at their hover pose with zero velocity, in the batch rows."""
        q, v = self._state["qpos"], self._state["qvel"]
        for i, (a, d) in enumerate(zip(self.world.object_qpos_adr, self.world.object_dof_adr)):
            sel = parked[:, i]
            if sel.any():
                q[sel, a : a + 7] = self._park[i]
                v[sel, d : d + 6] = 0.0

    def _pull(self, rows: np.ndarray | None = None) -> None:
        """Copy the batch's state and kinematics into the mirrors (all worlds, or ``rows``)."""
        sel = slice(None) if rows is None else rows
        for k, pub in self._published.items():
            self._np[k][sel] = self._state[k][sel]
            pub[sel] = self._np[k][sel]
        for k in ("xpos", "xquat", "cvel", "subtree_com", "qacc"):
            self._np[k][sel] = self._out[k][sel]
        self._np["sensordata"][sel] = self._out["sensordata"][sel, : self.world.model.nsensordata]

    def _run(self, fn, graph_attr: str) -> None:  # no graphs on this backend
        fn()

    def _kinematics(self) -> None:
        """Kinematics of the worlds whose state the caller changed (reset, set_scene)."""
        rows = self._push()
        if rows.any():
            ids = np.nonzero(rows)[0]
            self._call(self.batch.forward, ids, stage=_STAGE_VEL)
            self._pull(rows)

    def _call(self, fn, ids=None, **kw) -> np.ndarray:
        """Run a batch call; return the worlds where MuJoCo raised (they keep their state) (N,) bool."""
        failed = np.zeros(self.num_worlds, bool)
        try:
            fn(ids=ids, **kw)
        except SimulationError as e:
            failed[e.ids] = True
        return failed

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """One control step (``decimation`` physics steps), then failure detection and reset of bad worlds."""
        self._push()
        cf = self._np["contact_forces"]
        cf[:] = 0.0
        errored = np.zeros(self.num_worlds, bool)
        self._limit_hit[:] = False
        iterations = self.model.opt.iterations
        parked = self._parked_t.numpy()[:, : self.world.num_objects].astype(bool)
        for s in range(self.decimation):
            last = s == self.decimation - 1
            errored |= self._call(self.batch.step, nstep=1, stage=_STAGE_VEL if last else 0)
            if self.world.num_objects:
                self._pin(parked)
            if self.track_contacts:
                self._accumulate_contacts(cf)
            self._limit_hit |= self._out["solver_niter"][:, 0] >= iterations
        self._pull()
        if self.heightmap_in_step:
            self._cast_heightmap()
        self._handle_failures(errored)

    def _accumulate_contacts(self, cf: np.ndarray) -> None:
        """Running max over substeps of the net contact-force norm per robot body and category (N, 30, 4)."""
        n, nb, p = self.num_worlds, len(self._sensed), len(self._partner_cat) + self._total
        block = self._out["sensordata"][:, self._sensor_adr : self._sensor_adr + nb * p * 4].reshape(n, nb, p, 4)
        found, force = block[..., 0], block[..., 1:]  # (N, B, P) contacts, (N, B, P, 3) net force
        cats, starts = self._cats
        f = np.zeros((n, nb, 4, 3))
        f[:, :, cats] = np.add.reduceat(force[:, :, : len(self._partner_cat)], starts, axis=2)
        if self._total:  # furniture = all contacts - the others; zero (not round-off) where none touch furniture
            scene = force[:, :, -1] - force[:, :, :-1].sum(2)
            scene_found = found[:, :, -1] - found[:, :, :-1].sum(2)  # exact: contact counts
            f[:, :, CAT_SCENE] = np.where(scene_found[..., None] > 0, scene, 0.0)
        sel = np.ix_(np.arange(n), self._sensed)
        cf[sel] = np.maximum(cf[sel], np.sqrt((f * f).sum(-1)))

    # ------------------------------------------------------------------ heightmap
    def _grid_xy(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World x, y (N, R) of the heightmap cells: the grid in each robot's heading frame."""
        q = self.qpos
        yaw = _yaw(q[:, 3:7])[:, None]  # (N, 1)
        c, s = torch.cos(yaw), torch.sin(yaw)
        g = torch.as_tensor(self.heightmap_grid, dtype=torch.float32)  # (R, 2)
        return q[:, :1] + c * g[:, 0] - s * g[:, 1], q[:, 1:2] + s * g[:, 0] + c * g[:, 1]

    def _heightmap_from_boxes(self) -> None:
        """Floor (z = 0) and yawed furniture boxes in closed form: what downward rays would see (no casting)."""
        px, py = self._grid_xy()  # (N, R)
        centre = self.mocap_pos[:, self._box_mocap]  # (N, K, 3)
        byaw = _yaw(self.mocap_quat[:, self._box_mocap])[:, None]  # (N, 1, K)
        half = self._geom_size[:, self._box_geom][:, None]  # (N, 1, K, 3)
        dx, dy = px[..., None] - centre[:, None, :, 0], py[..., None] - centre[:, None, :, 1]  # (N, R, K)
        c, s = torch.cos(byaw), torch.sin(byaw)
        inside = ((c * dx + s * dy).abs() <= half[..., 0]) & ((c * dy - s * dx).abs() <= half[..., 1])
        top = torch.where(inside, (centre[..., 2] + half[..., 2].squeeze(1))[:, None], 0.0).amax(-1).clamp_min(0.0)
        self.heights.view(self.num_worlds, -1).copy_(top - self.qpos[:, 2:3])

    def _heightmap_from_rays(self) -> None:
        self._push()  # rays see the batch's state: include the caller's writes
        px, py = self._grid_xy()
        pnt = torch.stack([px, py, torch.full_like(px, self._z_top)], -1).double().numpy()  # (N, R, 3)
        dist, _ = self.batch.ray(pnt, np.array([0.0, 0.0, -1.0]), geomgroup=self._ray_groups_np, flg_static=True)
        hit_z = np.where(dist >= 0, self._z_top - dist, 0.0)  # no hit: the floor plane
        self._np["heights"].reshape(self.num_worlds, -1)[:] = hit_z - self._np["qpos"][:, 2:3]

    # ------------------------------------------------------------------ failures
    def _handle_failures(self, errored: np.ndarray | None = None) -> None:
        n = self.num_worlds
        errored = np.zeros(n, bool) if errored is None else errored
        warn = self.batch.warning[:, :, 1]
        new = warn - self._warn_seen  # (N, mjNWARNING) warnings raised during this step
        self._warn_seen[:] = warn
        nonfinite, runaway = self._state_failures()
        mj_nonfinite = torch.from_numpy(new[:, _NONFINITE_WARNINGS].any(1))
        nonfinite, runaway = nonfinite | mj_nonfinite, runaway & ~mj_nonfinite
        cons = torch.from_numpy(errored | (new[:, int(_W.mjWARN_CNSTRFULL)] > 0))
        contact = torch.from_numpy(new[:, int(_W.mjWARN_CONTACTFULL)] > 0)
        kinds = torch.stack([nonfinite, runaway, cons, contact])  # (4, N)
        self._failure_counts += kinds.sum(1)
        self._limit_counts[0] += int(self._limit_hit.sum())
        self._limit_hit[:] = False
        bad = kinds.any(0)
        self.bad_worlds.copy_(bad)
        if not bad.any():
            return
        self._send_home(bad)
        self._full_rows |= bad.numpy()
        self._kinematics()  # the home state's kinematics (the warp path leaves the failed substep's)

    # ------------------------------------------------------------------ reset
    def reset(self, env_ids, **state) -> None:
        """As ``SimulatorBase.reset``; the reset worlds' whole float64 state rows are rewritten."""
        ids = self._ids(env_ids)
        self._full_rows[ids.numpy()] = True
        super().reset(ids, **state)


__all__ = ["MujocoSimulator", "available_cpus", "contact_sensor_model"]
