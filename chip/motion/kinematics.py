"""Forward kinematics and finite-difference velocities of G1 motions.

Body frames are MuJoCo's body frames (``data.xpos`` / ``data.xquat``) of ``chip.robot.g1.load_model()``, in
``BODY_NAMES`` order (30 bodies, pelvis first), world frame, wxyz. Two implementations:

- ``fk_mujoco``: C MuJoCo ``mj_kinematics`` frame by frame (the reference, ~7 us/frame).
- ``fk_torch`` / ``fk_batched``: the same tree walk vectorised over frames in torch (any device; hinge, slide
  and free joints), checked against ``fk_mujoco`` in ``tests/test_motion_kinematics.py``; the motion library
  runs it on its device at load time (no cache: ~7 us/frame on a slow 2-core CPU, far less on a GPU).

Velocities are central finite differences at the clip's fps (one-sided on a clip's first/last frame), world
frame; angular velocity is the rotation vector of ``q[t+1] q[t-1]^-1`` divided by the elapsed time.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np
import torch
from tqdm import tqdm

from chip.robot import g1
from chip.utils.rotations import quat_mul
from chip.utils.rotations_np import quat_conj, quat_to_rotvec
from chip.utils.rotations_np import quat_mul as quat_mul_np

FK_CHUNK = 65536  # frames per vectorised FK chunk (~60 MB of float64 temporaries)


@lru_cache(maxsize=1)
def _robot_model() -> mujoco.MjModel:
    return g1.load_model()


def _check_qpos(qpos: np.ndarray, model: mujoco.MjModel) -> np.ndarray:
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos: expected shape (T, {model.nq}), got {qpos.shape}")
    return qpos


def fk_mujoco(qpos: np.ndarray, model: mujoco.MjModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Body positions (T, nbody-1, 3) and quaternions (T, nbody-1, 4) via C ``mj_kinematics`` per frame."""
    model = model or _robot_model()
    qpos = _check_qpos(qpos, model)
    data = mujoco.MjData(model)
    pos = np.empty((len(qpos), model.nbody - 1, 3))
    quat = np.empty((len(qpos), model.nbody - 1, 4))
    for i, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos[i], quat[i] = data.xpos[1:], data.xquat[1:]
    return pos, quat


def _qmul(a: tuple, b: tuple) -> tuple:
    """``a ⊗ b`` (``chip.utils.rotations.quat_mul``) of quaternions given as (w, x, y, z) components; ``b`` may
    hold scalars (a fixed body or joint rotation), broadcast against ``a``'s (n,) tensors."""
    ref = a[0]
    qb = torch.stack(torch.broadcast_tensors(*(torch.as_tensor(c, dtype=ref.dtype, device=ref.device) for c in b)), -1)
    return quat_mul(torch.stack(a, -1), qb).unbind(-1)


def _qrot(q: tuple, v: tuple) -> tuple:
    """Rotate vector components ``v`` (x, y, z) by quaternion components ``q``; v may hold scalars."""
    w, x, y, z = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


def _fk_chunk(qpos: torch.Tensor, model: mujoco.MjModel) -> tuple[torch.Tensor, torch.Tensor]:
    """Vectorised tree walk over frames ``qpos (n, nq)``, mirroring MuJoCo's ``mj_kinematics``."""
    n = qpos.shape[0]
    out_pos = qpos.new_empty((n, model.nbody - 1, 3))
    out_quat = qpos.new_empty((n, model.nbody - 1, 4))
    one, zero = qpos.new_ones(n), qpos.new_zeros(n)
    xpos, xquat = [(zero, zero, zero)], [(one, zero, zero, zero)]  # per body: component tuples
    for b in range(1, model.nbody):
        p = model.body_parentid[b]
        pos = tuple(a + r for a, r in zip(xpos[p], _qrot(xquat[p], model.body_pos[b].tolist())))
        quat = _qmul(xquat[p], tuple(model.body_quat[b].tolist()))
        for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            adr, jtype = model.jnt_qposadr[j], model.jnt_type[j]
            if jtype == mujoco.mjtJoint.mjJNT_FREE:
                pos = tuple(qpos[:, adr + k] for k in range(3))
                norm = torch.linalg.vector_norm(qpos[:, adr + 3 : adr + 7], dim=1)
                quat = tuple(qpos[:, adr + 3 + k] / norm for k in range(4))
            elif jtype == mujoco.mjtJoint.mjJNT_HINGE:
                jp = model.jnt_pos[j].tolist()
                anchor = tuple(a + r for a, r in zip(pos, _qrot(quat, jp)))
                half = 0.5 * qpos[:, adr]
                s = torch.sin(half)
                quat = _qmul(quat, (torch.cos(half), *(s * a for a in model.jnt_axis[j].tolist())))
                pos = tuple(a - r for a, r in zip(anchor, _qrot(quat, jp)))
            elif jtype == mujoco.mjtJoint.mjJNT_SLIDE:
                axis = _qrot(quat, model.jnt_axis[j].tolist())
                pos = tuple(a + r * qpos[:, adr] for a, r in zip(pos, axis))
            else:
                raise NotImplementedError(f"fk_batched: joint {j} has unsupported type {jtype} (ball)")
        norm = torch.sqrt(sum(c * c for c in quat))
        quat = tuple(c / norm for c in quat)
        xpos.append(pos)
        xquat.append(quat)
        for k in range(3):
            out_pos[:, b - 1, k] = pos[k]
        for k in range(4):
            out_quat[:, b - 1, k] = quat[k]
    return out_pos, out_quat


def fk_torch(
    qpos: torch.Tensor, model: mujoco.MjModel | None = None, progress: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Body positions (T, nbody-1, 3) and quaternions (T, nbody-1, 4) on ``qpos``'s device and dtype."""
    model = model or _robot_model()
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos: expected shape (T, {model.nq}), got {tuple(qpos.shape)}")
    pos = qpos.new_empty((qpos.shape[0], model.nbody - 1, 3))
    quat = qpos.new_empty((qpos.shape[0], model.nbody - 1, 4))
    starts = range(0, qpos.shape[0], FK_CHUNK)
    for s in tqdm(starts, desc="forward kinematics", unit="chunk", disable=not progress or len(starts) < 2):
        pos[s : s + FK_CHUNK], quat[s : s + FK_CHUNK] = _fk_chunk(qpos[s : s + FK_CHUNK], model)
    return pos, quat


def fk_batched(qpos: np.ndarray, model: mujoco.MjModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Numpy front end of ``fk_torch`` (float64, CPU): body positions (T, 30, 3) and quaternions (T, 30, 4)."""
    model = model or _robot_model()
    qpos = torch.from_numpy(_check_qpos(qpos, model))
    pos, quat = fk_torch(qpos, model)
    return pos.numpy(), quat.numpy()


def neighbour_frames(lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For clips of ``lengths (C,)`` packed back to back: previous and next frame (F,) clamped to each clip."""
    lengths = np.asarray(lengths, dtype=np.int64)
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)  # (F,)
    ends = starts + np.repeat(lengths, lengths) - 1  # (F,) last frame of the clip
    idx = np.arange(int(lengths.sum()))
    return np.maximum(idx - 1, starts), np.minimum(idx + 1, ends)


def _elapsed(prev: np.ndarray, nxt: np.ndarray, dt: np.ndarray | float) -> np.ndarray:
    """Seconds between ``prev`` and ``nxt`` frames (F,), inf for one-frame clips (velocity 0)."""
    steps = (nxt - prev).astype(np.float64)
    return np.where(steps > 0, steps * dt, np.inf)


def linear_velocity(x: np.ndarray, prev: np.ndarray, nxt: np.ndarray, dt: np.ndarray | float) -> np.ndarray:
    """Finite-difference rate of ``x (F, ...)`` given neighbour frames (F,) and frame period ``dt`` (F,) or scalar."""
    el = _elapsed(prev, nxt, dt).reshape((-1,) + (1,) * (x.ndim - 1))
    return (x[nxt] - x[prev]) / el


def angular_velocity(q: np.ndarray, prev: np.ndarray, nxt: np.ndarray, dt: np.ndarray | float) -> np.ndarray:
    """World-frame angular velocity (F, ..., 3) of orientations ``q (F, ..., 4)`` wxyz by finite differences."""
    el = _elapsed(prev, nxt, dt).reshape((-1,) + (1,) * (q.ndim - 1))
    return quat_to_rotvec(quat_mul_np(q[nxt], quat_conj(q[prev]))) / el


@dataclass
class ClipKinematics:
    """Kinematics of one clip (T frames, 30 bodies in ``BODY_NAMES`` order), world frame, SI units."""

    body_pos: np.ndarray  # (T, 30, 3)
    body_quat: np.ndarray  # (T, 30, 4) wxyz
    body_lin_vel: np.ndarray  # (T, 30, 3) m/s
    body_ang_vel: np.ndarray  # (T, 30, 3) rad/s
    root_lin_vel: np.ndarray  # (T, 3)
    root_ang_vel: np.ndarray  # (T, 3)
    joint_vel: np.ndarray  # (T, 29) rad/s


def clip_kinematics(root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray, fps: float) -> ClipKinematics:
    """FK and finite-difference velocities for one clip given root pose (T, 3)/(T, 4) and joints (T, 29)."""
    qpos = np.concatenate([root_pos, root_quat, joint_pos], axis=1)  # (T, 36)
    body_pos, body_quat = fk_batched(qpos)
    prev, nxt = neighbour_frames(np.array([len(qpos)]))
    dt = 1.0 / fps
    return ClipKinematics(
        body_pos=body_pos,
        body_quat=body_quat,
        body_lin_vel=linear_velocity(body_pos, prev, nxt, dt),
        body_ang_vel=angular_velocity(body_quat, prev, nxt, dt),
        root_lin_vel=linear_velocity(np.asarray(root_pos, dtype=np.float64), prev, nxt, dt),
        root_ang_vel=angular_velocity(np.asarray(root_quat, dtype=np.float64), prev, nxt, dt),
        joint_vel=linear_velocity(np.asarray(joint_pos, dtype=np.float64), prev, nxt, dt),
    )
