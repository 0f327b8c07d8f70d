"""Batched G1 simulation on mujoco_warp with zero-copy torch views (GPU; the reference backend).

The step contract, the views and everything that only writes them are ``chip.sim.base.SimulatorBase``'s. Here:
every view is a warp array seen by torch without a copy (captured CUDA graphs keep the pointers, so
re-assigning one raises); ``step()`` is one CUDA graph on GPU: ``decimation`` ``mjw.step`` calls, parked
objects pinned and per-body contact forces accumulated after each, the kinematics of the new state, optionally
the heightmap (``heightmap_in_step``); failures also include a full constraint buffer and contacts lost to a
full contact buffer (fixed per-world buffers ``nconmax``/``njmax``).
"""

from __future__ import annotations

import os

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from chip.robot import g1
from chip.sim import kernels
from chip.sim.base import FAILURE_KINDS, SOLVER_LIMIT_NAMES, SimulatorBase, resolve_device
from chip.sim.builder import World

if not os.environ.get("CHIP_WARP_VERBOSE"):
    wp.config.log_level = wp.LOG_WARNING  # no per-module compile chatter

# solver limits: not failures (the step is still usable), counted per world and step instead of printed
SOLVER_LIMITS = dict(zip(SOLVER_LIMIT_NAMES, (mjw.OverflowType.ITERATIONS, mjw.OverflowType.LS_ITERATIONS)))


class WarpSimulator(SimulatorBase):
    """``num_worlds`` copies of a ``World`` stepped in parallel on ``device``.

    Args:
        world: from ``chip.sim.builder.build_world``.
        num_worlds: batch size N.
        device: 'cpu' (warp's CPU backend; tests) or 'cuda[:N]'.
        options: keyword-only, ``SimulatorBase``'s (decimation, buffer sizes, heightmap, contacts, CUDA graph).
    """

    backend = "warp"
    _VIEW_NOTE = "a fixed buffer shared with warp (CUDA graphs keep its pointer)"

    def __init__(self, world: World, num_worlds: int, device: str = "cuda", **options) -> None:
        super().__init__(world, num_worlds, device, **options)
        mjm = world.model
        self.nconmax = self.nconmax or 24 + 8 * world.num_objects + (16 if world.num_scene_boxes else 0)
        self.njmax = self.njmax or 4 * self.nconmax + 40

        mjd = mujoco.MjData(mjm)
        self._home_qpos_np = self._home_qpos(mjm)
        mjd.qpos[:] = self._home_qpos_np
        mjd.ctrl[:] = g1.DEFAULT_JOINT_POS
        mujoco.mj_forward(mjm, mjd)

        with wp.ScopedDevice(self.device):
            batch = {}
            if world.num_scene_boxes:
                batch = {"geom_size": num_worlds, "geom_rbound": num_worlds, "geom_aabb": num_worlds}
            self.m = mjw.put_model(mjm, batch_sizes=batch)
            # MJWarp printf's every world that hits a solver limit (thousands of lines); count them instead
            self.m.opt.warn_overflow = int(self.m.opt.warn_overflow) & ~int(sum(SOLVER_LIMITS.values()))
            self.d = mjw.put_data(mjm, mjd, nworld=num_worlds, nconmax=self.nconmax, njmax=self.njmax)
            self._alloc_buffers()
        self._make_views()
        self._graph = None
        self._kin_graph = None
        self._use_graph = self.use_cuda_graph and self.device.startswith("cuda")
        self._ready = True

    # ------------------------------------------------------------------ setup
    def _alloc_buffers(self) -> None:
        n, w = self.num_worlds, self.world
        nb = len(g1.BODY_NAMES)
        self._force_sum = wp.zeros((n, nb, 4), dtype=wp.vec3)
        self._force_max = wp.zeros((n, nb, 4), dtype=float)
        self._contact_count = wp.zeros(n, dtype=int)
        self._geom_robot_body = wp.array(w.geom_robot_body.astype(np.int32), dtype=int)
        self._geom_category = wp.array(w.geom_category.astype(np.int32), dtype=int)
        m = max(w.num_objects, 1)
        self._parked = wp.ones((n, m), dtype=int)
        self._obj_qpos_adr = wp.array(np.resize(w.object_qpos_adr, m).astype(np.int32), dtype=int)
        self._obj_dof_adr = wp.array(np.resize(w.object_dof_adr, m).astype(np.int32), dtype=int)
        park = w.object_park_pose() if w.num_objects else np.zeros((1, 7))
        self._park_pose = wp.array(park.astype(np.float32), dtype=float)
        r = self.heightmap_size**2
        self._grid = wp.array(self.heightmap_grid.astype(np.float32), dtype=wp.vec2)
        self._ray_pnt = wp.zeros((n, r), dtype=wp.vec3)
        self._ray_vec = wp.zeros((n, r), dtype=wp.vec3)
        self._ray_dist = wp.zeros((n, r), dtype=float)
        self._ray_geom = wp.zeros((n, r), dtype=int)
        self._ray_normal = wp.zeros((n, r), dtype=wp.vec3)
        self._ray_exclude = wp.full(r, -1, dtype=int)
        self._heights = wp.zeros((n, r), dtype=float)
        self._ray_groups = wp.types.vector(6, dtype=int)(*self._ray_groups_np.tolist())
        self._box_mocap = wp.array(np.asarray(self.world.scene_mocap_ids, dtype=np.int32), dtype=int)
        self._box_geom = wp.array(np.asarray(self.world.scene_geom_ids, dtype=np.int32), dtype=int)

    def _make_views(self) -> None:
        t = wp.to_torch
        d = self.d
        views = {
            "qpos": t(d.qpos),
            "qvel": t(d.qvel),
            "ctrl": t(d.ctrl),
            "qacc": t(d.qacc),
            "qacc_warmstart": t(d.qacc_warmstart),
            "xpos": t(d.xpos),
            "xquat": t(d.xquat),
            "cvel": t(d.cvel),
            "subtree_com": t(d.subtree_com),
            "sensordata": t(d.sensordata),
            "mocap_pos": t(d.mocap_pos),
            "mocap_quat": t(d.mocap_quat),
            "contact_forces": t(self._force_max),
            "heights": t(self._heights).view(self.num_worlds, self.heightmap_size, self.heightmap_size),
        }
        for name, view in views.items():
            object.__setattr__(self, name, view)
        self._nefc = t(d.nefc)
        self._nacon = t(d.nacon)
        self._contact_count_t = t(self._contact_count)
        self._parked_t = t(self._parked)
        if self.world.num_scene_boxes:
            self._geom_size = t(self.m.geom_size)  # (N, ngeom, 3)
            self._geom_rbound = t(self.m.geom_rbound)  # (N, ngeom)
            self._geom_aabb = t(self.m.geom_aabb)  # (N, ngeom, 2, 3)
        self._init_state_tensors()
        self._overflow = t(d.overflow)  # (N,) int bitmask of the last control step
        self._limit_bits = torch.tensor([int(b) for b in SOLVER_LIMITS.values()], dtype=torch.int32, device=self.device)

    # ------------------------------------------------------------------ stepping
    def _physics_substeps(self) -> None:
        w = self.world
        d = self.d
        self._force_max.zero_()
        self._contact_count.zero_()
        d.overflow.zero_()  # MJWarp only ever ORs bits in: per control step
        for _ in range(self.decimation):
            mjw.step(self.m, d)
            if w.num_objects:
                wp.launch(
                    kernels.pin_parked_objects,
                    dim=(self.num_worlds, w.num_objects),
                    inputs=[self._parked, self._obj_qpos_adr, self._obj_dof_adr, self._park_pose, d.qpos, d.qvel],
                )
            if not self.track_contacts:
                continue
            self._contact_count.zero_()
            wp.launch(
                kernels.accumulate_contact_forces,
                dim=d.naconmax,
                inputs=[
                    self.m.opt.cone,
                    d.nacon,
                    d.contact.frame,
                    d.contact.friction,
                    d.contact.dim,
                    d.contact.efc_address,
                    d.contact.adhesion,
                    d.contact.worldid,
                    d.contact.geom,
                    d.efc.force,
                    d.njmax,
                    self._geom_robot_body,
                    self._geom_category,
                    self._force_sum,
                    self._contact_count,
                ],
            )
            wp.launch(
                kernels.reduce_contact_forces, dim=self._force_sum.shape, inputs=[self._force_sum, self._force_max]
            )
        self._kinematics()  # body poses/velocities of the new state (see the step contract)
        if self.heightmap_in_step:
            self._cast_heightmap()

    def _heightmap_from_boxes(self) -> None:
        n, r = self._ray_pnt.shape
        wp.launch(
            kernels.heightmap_from_boxes,
            dim=(n, r),
            inputs=[
                self.d.qpos,
                self._grid,
                self.d.mocap_pos,
                self.d.mocap_quat,
                self.m.geom_size,
                self._box_mocap,
                self._box_geom,
                self._heights,
            ],
        )

    def _heightmap_from_rays(self) -> None:
        n, r = self._ray_pnt.shape
        wp.launch(
            kernels.heightmap_ray_origins,
            dim=(n, r),
            inputs=[self.d.qpos, self._grid, self._z_top, self._ray_pnt, self._ray_vec],
        )
        mjw.rays(
            self.m,
            self.d,
            self._ray_pnt,
            self._ray_vec,
            self._ray_groups,
            True,
            self._ray_exclude,
            self._ray_dist,
            self._ray_geom,
            self._ray_normal,
        )
        wp.launch(
            kernels.heightmap_from_hits, dim=(n, r), inputs=[self.d.qpos, self._ray_dist, self._z_top, self._heights]
        )

    def _run(self, fn, graph_attr: str) -> None:
        with wp.ScopedDevice(self.device):
            if not self._use_graph:
                fn()
                return
            graph = getattr(self, graph_attr)
            if graph is None:
                fn()  # this call's work, eagerly: also compiles kernels and allocates scratch before capture
                with wp.ScopedCapture() as capture:  # records for later calls; executes nothing now
                    fn()
                object.__setattr__(self, graph_attr, capture.graph)
                return
            wp.capture_launch(graph)

    def step(self) -> None:
        """One control step (``decimation`` physics steps), then failure detection and reset of bad worlds."""
        self._run(self._physics_substeps, "_graph")
        self._handle_failures()

    def _kinematics(self) -> None:
        mjw.kinematics(self.m, self.d)
        mjw.com_pos(self.m, self.d)
        mjw.com_vel(self.m, self.d)

    def heightmap(self) -> torch.Tensor:
        with wp.ScopedDevice(self.device):
            return super().heightmap()

    # ------------------------------------------------------------------ failures
    def _handle_failures(self) -> None:
        nonfinite, runaway = self._state_failures()
        cons = self._nefc >= self.njmax
        contact = (self._nacon >= self.d.naconmax) & (self._contact_count_t >= self.nconmax)
        kinds = torch.stack([nonfinite, runaway, cons, contact])  # (4, N)
        self._failure_counts += kinds.sum(1)
        self._limit_counts += ((self._overflow[None, :].int() & self._limit_bits[:, None]) != 0).sum(1)
        bad = kinds.any(0)
        self.bad_worlds.copy_(bad)
        self._send_home(bad)


__all__ = ["FAILURE_KINDS", "WarpSimulator", "resolve_device"]
