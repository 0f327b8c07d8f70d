"""What both simulator backends share: ``SimulatorBase`` owns the step contract below, the torch views' names
and guards, argument checks, the heightmap grid, failure bookkeeping, ``reset``/``set_active_objects``/
``set_scene`` (they only write the views) and the world-frame state properties. The backends are siblings:
``chip.sim.simulator.WarpSimulator`` (MuJoCo-Warp, zero-copy views of warp arrays; GPU, the reference) and
``chip.sim.mujoco_backend.MujocoSimulator`` (C MuJoCo batch, float32 mirrors; CPU). A backend provides
``step``, ``_kinematics``, ``_run``, ``_heightmap_from_boxes`` and ``_heightmap_from_rays``.

Step contract
-------------
1. Write the PD targets in place: ``sim.ctrl[:] = targets`` (``(N, 29)``, Unitree joint order). Every view
   (``qpos``, ``qvel``, ``ctrl``, ``xpos``, ...) is a fixed buffer shared with warp: re-assigning an attribute
   raises, because captured CUDA graphs keep the pointers.
2. ``sim.step()`` advances ``decimation`` physics steps (one CUDA graph on GPU). Inside, parked objects are
   pinned after every physics step and per-body contact forces are accumulated; optionally the heightmap is
   ray-cast at the end (``heightmap_in_step``).
3. After ``step()``: ``qpos``/``qvel`` hold the new state and ``xpos``, ``xquat``, ``cvel``, ``subtree_com``
   hold its kinematics (recomputed after the last substep, inside the graph: plain ``mj_step`` would leave
   them at the start of that substep, 5 ms stale, and a reset of *any* world would refresh them for all, so a
   world's observation would depend on its neighbours' resets); ``sensordata`` is from the last substep;
   ``contact_forces`` holds, per robot body and contact category, the maximum over the substeps of the net
   contact-force norm [N].
4. Failure handling: worlds with non-finite or runaway state, a full constraint buffer, or contacts lost to a
   full contact buffer are flagged in ``bad_worlds`` ``(N,) bool``, reset to the home state (stand keyframe,
   objects parked) and counted in ``failure_counts``. Other worlds are untouched. Callers terminate the
   flagged episodes.
5. ``sim.reset(env_ids, ...)`` writes the given states into those worlds only and recomputes kinematics.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from chip.robot import g1
from chip.sim.builder import GROUP_FLOOR, GROUP_OBJECT, GROUP_SCENE, World
from chip.utils.rotations import quat_apply, quat_apply_inv, quat_from_yaw

VIEW_NAMES = (
    "qpos",
    "qvel",
    "ctrl",
    "qacc",
    "qacc_warmstart",
    "xpos",
    "xquat",
    "cvel",
    "subtree_com",
    "sensordata",
    "mocap_pos",
    "mocap_quat",
    "contact_forces",
    "heights",
)
FAILURE_KINDS = ("nonfinite", "runaway", "constraint_overflow", "contact_overflow")
SOLVER_LIMIT_NAMES = ("solver_iterations", "linesearch_iterations")  # counted, not failures
RUNAWAY_QVEL, RUNAWAY_ROOT_POS = 1e3, 1e4  # |qvel| [rad/s, m/s], |root position| [m] beyond which a world ran away


def resolve_device(device: str) -> str:
    """Validate a device string ('cpu', 'cuda', 'cuda:N') and return the canonical form."""
    if device == "cpu":
        return "cpu"
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but torch sees no CUDA device; use device='cpu'")
        index = int(device.split(":")[1]) if ":" in device else 0
        if index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r} does not exist; {torch.cuda.device_count()} CUDA device(s) found")
        return f"cuda:{index}"
    raise ValueError(f"unknown device {device!r}; expected 'cpu', 'cuda' or 'cuda:N'")


class SimulatorBase:
    """``num_worlds`` copies of a ``World`` on ``device``: the parts both backends share (module docstring).

    Options (keyword-only, the same for both backends):
        decimation: physics steps per control step (4 x 0.005 s = 50 Hz control).
        nconmax: contacts per world (MuJoCo-Warp's shared buffer holds ``nconmax * N``; None: sized from the
            world; C MuJoCo grows its own).
        njmax: constraint rows per world (as ``nconmax``).
        heightmap_in_step: compute the heightmap inside every ``step()``.
        heightmap_size / heightmap_extent: grid cells per side / side length [m] of the heightmap.
        heightmap_objects: whether object geoms show in the heightmap (floor and scene always do); without them
            the heightmap is computed in closed form from the furniture boxes (exact, no ray casting).
        track_contacts: accumulate per-body contact forces every substep (``contact_forces``); with ``False``
            only non-finite/runaway state and constraint overflow are detected.
        use_cuda_graph: capture ``step()`` as one CUDA graph (MuJoCo-Warp on CUDA only).

    A backend's ``__init__`` calls ``super().__init__`` first (checks, shared settings, heightmap grid), builds
    its engine state and the ``VIEW_NAMES`` tensors, then calls ``_init_state_tensors()`` and sets
    ``_ready = True`` (from then on the views cannot be re-assigned).
    """

    backend = "base"
    _VIEW_NOTE = "a fixed buffer"  # why a view may not be re-assigned (backend-specific wording)

    def __init__(
        self,
        world: World,
        num_worlds: int,
        device: str,
        *,
        decimation: int = 4,
        nconmax: int | None = None,
        njmax: int | None = None,
        heightmap_in_step: bool = False,
        heightmap_size: int = 16,
        heightmap_extent: float = 1.6,
        heightmap_objects: bool = True,
        track_contacts: bool = True,
        use_cuda_graph: bool = True,
    ) -> None:
        if num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {num_worlds}")
        if decimation < 1:
            raise ValueError(f"decimation must be >= 1, got {decimation}")
        self._ready = False
        self.world = world
        self.num_worlds = num_worlds
        self.device = resolve_device(device)
        self.decimation = decimation
        self.nconmax, self.njmax, self.use_cuda_graph = nconmax, njmax, use_cuda_graph
        self.dt = decimation * world.model.opt.timestep
        self.heightmap_in_step = heightmap_in_step
        self.track_contacts = track_contacts
        self._home_qpos_np = self._home_qpos(world.model)
        # heightmap: cell centres of an hm_size^2 grid over hm_extent^2 m, x forward, y left (heading frame)
        self.heightmap_size, self.heightmap_extent = heightmap_size, heightmap_extent
        c = (np.arange(heightmap_size) + 0.5) / heightmap_size * heightmap_extent - heightmap_extent / 2
        gx, gy = np.meshgrid(c, c, indexing="ij")
        self.heightmap_grid = np.stack([gx.ravel(), gy.ravel()], -1)  # (R, 2)
        self._z_top = 3.0  # ray origins' height [m]
        groups = np.zeros(mujoco.mjNGROUP, np.uint8)  # geom groups the heightmap sees
        groups[GROUP_FLOOR] = groups[GROUP_SCENE] = 1
        groups[GROUP_OBJECT] = int(heightmap_objects)
        self._ray_groups_np = groups
        # without objects the heightmap sees only the floor and the yawed furniture boxes: computed in closed
        # form (exact, no ray casting) when the world has furniture slots with batched sizes
        self._heightmap_boxes = not heightmap_objects and world.num_scene_boxes > 0

    def _home_qpos(self, mjm: mujoco.MjModel) -> np.ndarray:
        q = np.zeros(mjm.nq)
        q[0:3], q[3:7] = g1.STAND_ROOT_POS, g1.STAND_ROOT_QUAT
        q[self.world.robot_joint_qpos_adr] = g1.DEFAULT_JOINT_POS
        for i, pose in enumerate(self.world.object_park_pose()):
            a = self.world.object_qpos_adr[i]
            q[a : a + 7] = pose
        return q

    def _init_state_tensors(self) -> None:
        """Index tables, the home state and the failure counters, on ``device``."""
        dev, w = self.device, self.world
        self.home_qpos = torch.tensor(self._home_qpos_np, dtype=torch.float32, device=dev)
        self._robot_bodies = torch.as_tensor(w.robot_body_ids, device=dev)
        self._object_bodies = torch.as_tensor(w.object_body_ids, device=dev)
        self._joint_qadr = torch.as_tensor(w.robot_joint_qpos_adr, device=dev)
        self._joint_dadr = torch.as_tensor(w.robot_joint_dof_adr, device=dev)
        self.bad_worlds = torch.zeros(self.num_worlds, dtype=torch.bool, device=dev)
        self._failure_counts = torch.zeros(len(FAILURE_KINDS), dtype=torch.long, device=dev)
        self._limit_counts = torch.zeros(len(SOLVER_LIMIT_NAMES), dtype=torch.long, device=dev)

    def __setattr__(self, name: str, value) -> None:
        if name in VIEW_NAMES and getattr(self, "_ready", False):
            raise AttributeError(
                f"WarpSimulator.{name} is {self._VIEW_NOTE}; write in place instead, "
                f"e.g. sim.{name}[:] = value or sim.{name}.copy_(value)"
            )
        object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ backend hooks
    def step(self) -> None:
        """One control step (``decimation`` physics steps), then failure detection and reset of bad worlds."""
        raise NotImplementedError

    def _kinematics(self) -> None:
        raise NotImplementedError

    def _run(self, fn, graph_attr: str) -> None:
        raise NotImplementedError

    def _heightmap_from_boxes(self) -> None:
        raise NotImplementedError

    def _heightmap_from_rays(self) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ heightmap
    def _cast_heightmap(self) -> None:
        if self._heightmap_boxes:
            self._heightmap_from_boxes()
        else:
            self._heightmap_from_rays()

    def heightmap(self) -> torch.Tensor:
        """(N, S, S) scene height minus robot base height on the heading-aligned grid (x rows, y columns)."""
        if not self.heightmap_in_step:
            self._cast_heightmap()
        return self.heights

    # ------------------------------------------------------------------ failures
    def _state_failures(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(nonfinite, runaway) (N,) bool of the current state; runaway excludes nonfinite."""
        qpos, qvel = self.qpos, self.qvel
        nonfinite = ~(torch.isfinite(qpos).all(1) & torch.isfinite(qvel).all(1) & torch.isfinite(self.qacc).all(1))
        runaway = (qvel.abs() > RUNAWAY_QVEL).any(1) | (qpos[:, :3].abs() > RUNAWAY_ROOT_POS).any(1)
        return nonfinite, runaway & ~nonfinite

    def _send_home(self, bad: torch.Tensor) -> None:
        """Worlds ``bad`` (N,) bool back to the home state, branch-free (no host sync)."""
        m = bad[:, None]
        self.qpos.copy_(torch.where(m, self.home_qpos, self.qpos))
        self.qvel.masked_fill_(m, 0.0)
        self.qacc.masked_fill_(m, 0.0)
        self.qacc_warmstart.masked_fill_(m, 0.0)
        self.contact_forces.masked_fill_(bad[:, None, None], 0.0)

    @property
    def failure_counts(self) -> dict[str, int]:
        """Cumulative number of bad worlds per failure kind (syncs the device; call at logging time)."""
        return dict(zip(FAILURE_KINDS, self._failure_counts.tolist()))

    @property
    def solver_limit_counts(self) -> dict[str, int]:
        """Cumulative world-steps whose solver hit its iteration / linesearch limit (syncs the device)."""
        return dict(zip(SOLVER_LIMIT_NAMES, self._limit_counts.tolist()))

    # ------------------------------------------------------------------ reset / per-world layout
    def _ids(self, env_ids) -> torch.Tensor:
        if env_ids is None:
            return torch.arange(self.num_worlds, device=self.device)
        ids = torch.as_tensor(env_ids, device=self.device)
        if ids.dtype == torch.bool:
            if ids.shape != (self.num_worlds,):
                raise ValueError(f"boolean env mask must have shape ({self.num_worlds},), got {tuple(ids.shape)}")
            ids = ids.nonzero().squeeze(-1)
        if ids.dtype not in (torch.int32, torch.int64) or ids.dim() != 1:
            raise TypeError(
                f"env_ids must be a 1-D integer tensor or an (N,) bool mask, got {ids.dtype} {tuple(ids.shape)}"
            )
        # range check on host-side ids only: on the GPU it would cost a device sync on every reset
        if ids.device.type == "cpu" and ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.num_worlds):
            raise IndexError(f"env_ids out of range [0, {self.num_worlds})")
        return ids.long()

    def _check(self, name: str, value, shape: tuple[int, ...]) -> torch.Tensor:
        if not isinstance(value, torch.Tensor):
            value = torch.as_tensor(np.asarray(value), dtype=torch.float32)
        if not value.is_floating_point():
            raise TypeError(f"{name} must be a floating-point tensor, got {value.dtype}")
        if tuple(value.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(value.shape)}")
        return value.to(self.device, torch.float32)

    def reset(
        self,
        env_ids,
        root_pos=None,
        root_quat=None,
        joint_pos=None,
        root_lin_vel=None,
        root_ang_vel=None,
        joint_vel=None,
        object_pos=None,
        object_quat=None,
        object_lin_vel=None,
        object_ang_vel=None,
    ) -> None:
        """Write states into worlds ``env_ids`` (index tensor or (N,) bool mask) and recompute kinematics.

        Shapes (E = number of selected worlds, M = objects): root_pos (E,3), root_quat (E,4) wxyz,
        joint_pos/joint_vel (E,29), root_lin_vel/root_ang_vel (E,3) world frame, object_pos (E,M,3),
        object_quat (E,M,4), object_lin_vel/object_ang_vel (E,M,3) world frame. Omitted fields get the home
        state (stand keyframe, zero velocity); omitted object poses keep the objects where they are.
        """
        ids = self._ids(env_ids)
        e, m = ids.numel(), self.world.num_objects
        qpos = self.home_qpos.expand(e, -1).clone()
        qvel = torch.zeros(e, self.qvel.shape[1], device=self.device)
        if root_pos is not None:
            qpos[:, 0:3] = self._check("root_pos", root_pos, (e, 3))
        if root_quat is not None:
            q = self._check("root_quat", root_quat, (e, 4))
            qpos[:, 3:7] = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        if joint_pos is not None:
            qpos[:, self._joint_qadr] = self._check("joint_pos", joint_pos, (e, g1.NUM_JOINTS))
        if root_lin_vel is not None:
            qvel[:, 0:3] = self._check("root_lin_vel", root_lin_vel, (e, 3))
        if root_ang_vel is not None:  # free-joint angular velocity is in the body frame
            qvel[:, 3:6] = quat_apply_inv(qpos[:, 3:7], self._check("root_ang_vel", root_ang_vel, (e, 3)))
        if joint_vel is not None:
            qvel[:, self._joint_dadr] = self._check("joint_vel", joint_vel, (e, g1.NUM_JOINTS))
        for i in range(m):
            a, dv = int(self.world.object_qpos_adr[i]), int(self.world.object_dof_adr[i])
            qpos[:, a : a + 7] = self.qpos[ids, a : a + 7]
            if object_pos is not None:
                qpos[:, a : a + 3] = self._check("object_pos", object_pos, (e, m, 3))[:, i]
            if object_quat is not None:
                q = self._check("object_quat", object_quat, (e, m, 4))[:, i]
                qpos[:, a + 3 : a + 7] = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            if object_lin_vel is not None:
                qvel[:, dv : dv + 3] = self._check("object_lin_vel", object_lin_vel, (e, m, 3))[:, i]
            if object_ang_vel is not None:
                w_ang = self._check("object_ang_vel", object_ang_vel, (e, m, 3))[:, i]
                qvel[:, dv + 3 : dv + 6] = quat_apply_inv(qpos[:, a + 3 : a + 7], w_ang)
        self.qpos[ids] = qpos
        self.qvel[ids] = qvel
        self.qacc_warmstart[ids] = 0.0
        self.contact_forces[ids] = 0.0
        self._run(self._kinematics, "_kin_graph")

    def set_active_objects(self, env_ids, active) -> None:
        """Choose which objects take part in worlds ``env_ids``: ``active (E, M) bool``; the rest are parked.

        Newly parked objects jump to their hover pose; newly activated ones stay parked until ``reset`` gives
        them a pose (call ``reset`` with ``object_pos``/``object_quat`` right after).
        """
        ids = self._ids(env_ids)
        m = self.world.num_objects
        active = torch.as_tensor(active, device=self.device)
        if active.dtype != torch.bool or tuple(active.shape) != (ids.numel(), m):
            raise ValueError(
                f"active must be a bool tensor of shape ({ids.numel()}, {m}), got {active.dtype} {tuple(active.shape)}"
            )
        if m == 0:
            return
        self._parked_t[ids] = (~active).int()
        park = torch.as_tensor(self.world.object_park_pose(), dtype=torch.float32, device=self.device)
        for i in range(m):
            a = int(self.world.object_qpos_adr[i])
            sel = ids[~active[:, i]]
            self.qpos[sel, a : a + 7] = park[i]

    def set_scene(self, env_ids, box_pos, box_half, box_yaw, valid=None) -> None:
        """Furniture of worlds ``env_ids``: oriented boxes ``box_pos (E,K,3)``, half sizes ``box_half (E,K,3)``,
        yaw ``box_yaw (E,K)`` (K <= scene slots); ``valid (E,K) bool`` marks used boxes (default all).
        Unused slots are parked below the floor. Updates the batched ``geom_size``/``geom_rbound``/``geom_aabb``.
        """
        k_max = self.world.num_scene_boxes
        if k_max == 0:
            raise ValueError("this world has no furniture slots; build it with WorldConfig(scene_boxes=K)")
        ids = self._ids(env_ids)
        e = ids.numel()
        box_pos = torch.as_tensor(box_pos, dtype=torch.float32, device=self.device)
        if box_pos.dim() != 3 or box_pos.shape[0] != e or box_pos.shape[2] != 3 or box_pos.shape[1] > k_max:
            raise ValueError(f"box_pos must have shape ({e}, K<={k_max}, 3), got {tuple(box_pos.shape)}")
        k = box_pos.shape[1]
        box_half = self._check("box_half", box_half, (e, k, 3))
        box_yaw = self._check("box_yaw", box_yaw, (e, k))
        valid = (
            torch.ones(e, k, dtype=torch.bool, device=self.device)
            if valid is None
            else torch.as_tensor(valid, device=self.device).bool()
        )
        if tuple(valid.shape) != (e, k):
            raise ValueError(f"valid must have shape ({e}, {k}), got {tuple(valid.shape)}")
        if (box_half[valid] <= 0).any():
            raise ValueError("box_half must be > 0 for every valid box")
        pos = torch.full((e, k_max, 3), 0.0, device=self.device)
        pos[:] = torch.tensor([0.0, 0.0, -10.0], device=self.device)
        half = torch.full((e, k_max, 3), 0.1, device=self.device)
        yaw = torch.zeros(e, k_max, device=self.device)
        pos[:, :k] = torch.where(valid[..., None], box_pos, pos[:, :k])
        half[:, :k] = torch.where(valid[..., None], box_half, half[:, :k])
        yaw[:, :k] = torch.where(valid, box_yaw, yaw[:, :k])
        mocap = torch.as_tensor(self.world.scene_mocap_ids, device=self.device)
        geoms = torch.as_tensor(self.world.scene_geom_ids, device=self.device)
        self.mocap_pos[ids[:, None], mocap[None, :]] = pos
        self.mocap_quat[ids[:, None], mocap[None, :]] = quat_from_yaw(yaw)
        self._geom_size[ids[:, None], geoms[None, :]] = half
        self._geom_rbound[ids[:, None], geoms[None, :]] = half.norm(dim=-1)
        aabb = torch.stack([torch.zeros_like(half), half], dim=2)  # (E, K, 2, 3) centre, half size
        self._geom_aabb[ids[:, None], geoms[None, :]] = aabb
        self._run(self._kinematics, "_kin_graph")

    # ------------------------------------------------------------------ robot / object state (world frame)
    @property
    def root_pos(self) -> torch.Tensor:  # (N, 3)
        return self.qpos[:, 0:3]

    @property
    def root_quat(self) -> torch.Tensor:  # (N, 4) wxyz
        return self.qpos[:, 3:7]

    @property
    def joint_pos(self) -> torch.Tensor:  # (N, 29)
        return self.qpos[:, self._joint_qadr]

    @property
    def joint_vel(self) -> torch.Tensor:  # (N, 29)
        return self.qvel[:, self._joint_dadr]

    @property
    def root_lin_vel_w(self) -> torch.Tensor:  # (N, 3)
        return self.qvel[:, 0:3]

    @property
    def root_ang_vel_w(self) -> torch.Tensor:  # (N, 3)
        return quat_apply(self.root_quat, self.qvel[:, 3:6])

    @property
    def body_pos_w(self) -> torch.Tensor:  # (N, 30, 3)
        return self.xpos[:, self._robot_bodies]

    @property
    def body_quat_w(self) -> torch.Tensor:  # (N, 30, 4)
        return self.xquat[:, self._robot_bodies]

    def _body_vel(self, bodies: torch.Tensor, root_body: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cvel = self.cvel[:, bodies]  # (N, B, 6) [ang, lin] at the subtree com of the tree root
        ang, lin = cvel[..., :3], cvel[..., 3:]
        offset = self.xpos[:, bodies] - self.subtree_com[:, root_body]
        return lin + torch.cross(ang, offset, dim=-1), ang

    @property
    def body_lin_vel_w(self) -> torch.Tensor:  # (N, 30, 3) at body origins
        return self._body_vel(self._robot_bodies, self._robot_bodies[:1])[0]

    @property
    def body_ang_vel_w(self) -> torch.Tensor:  # (N, 30, 3)
        return self.cvel[:, self._robot_bodies, :3]

    @property
    def object_pos_w(self) -> torch.Tensor:  # (N, M, 3)
        return self.xpos[:, self._object_bodies]

    @property
    def object_quat_w(self) -> torch.Tensor:  # (N, M, 4)
        return self.xquat[:, self._object_bodies]

    @property
    def object_lin_vel_w(self) -> torch.Tensor:  # (N, M, 3)
        return self._body_vel(self._object_bodies, self._object_bodies)[0]

    @property
    def object_ang_vel_w(self) -> torch.Tensor:  # (N, M, 3)
        return self.cvel[:, self._object_bodies, :3]

    @property
    def object_active(self) -> torch.Tensor:  # (N, M) bool
        return self._parked_t[:, : self.world.num_objects] == 0


__all__ = ["FAILURE_KINDS", "SOLVER_LIMIT_NAMES", "VIEW_NAMES", "SimulatorBase", "resolve_device"]
