"""Warp kernels of the sim layer: pure functions of arrays, launched (and graph-captured) by ``WarpSimulator``."""

from __future__ import annotations

import warp as wp
from mujoco_warp._src.support import contact_force_fn  # pinned mujoco-warp 4.0.0
from mujoco_warp._src.types import vec5


@wp.kernel
def pin_parked_objects(
    parked: wp.array2d[int],  # (N, M) 1 = parked
    qpos_adr: wp.array[int],  # (M,)
    dof_adr: wp.array[int],  # (M,)
    park_pose: wp.array2d[float],  # (M, 7)
    qpos: wp.array2d[float],  # (N, nq) out
    qvel: wp.array2d[float],  # (N, nv) out
):
    """Hold every parked object at its hover pose with zero velocity."""
    w, i = wp.tid()
    if parked[w, i] == 0:
        return
    a = qpos_adr[i]
    for k in range(7):
        qpos[w, a + k] = park_pose[i, k]
    d = dof_adr[i]
    for k in range(6):
        qvel[w, d + k] = 0.0


@wp.kernel
def accumulate_contact_forces(
    opt_cone: int,
    nacon: wp.array[int],  # (1,)
    contact_frame: wp.array[wp.mat33],
    contact_friction: wp.array[vec5],
    contact_dim: wp.array[int],
    contact_efc_address: wp.array2d[int],
    contact_adhesion: wp.array[float],
    contact_worldid: wp.array[int],
    contact_geom: wp.array[wp.vec2i],
    efc_force: wp.array2d[float],
    njmax: int,
    geom_robot_body: wp.array[int],  # (ngeom,) robot body index or -1
    geom_category: wp.array[int],  # (ngeom,) category when this geom is the other side
    force_sum: wp.array3d[wp.vec3],  # (N, 30, 4) out: net world-frame force per robot body and category
    contact_count: wp.array[int],  # (N,) out: contacts per world
):
    """Sum the world-frame contact force on each robot body, split by the kind of geom it touches."""
    cid = wp.tid()
    if cid >= nacon[0]:
        return
    w = contact_worldid[cid]
    wp.atomic_add(contact_count, w, 1)
    f6 = contact_force_fn(
        opt_cone,
        contact_frame,
        contact_friction,
        contact_dim,
        contact_efc_address,
        contact_adhesion,
        efc_force,
        njmax,
        nacon,
        w,
        cid,
        True,
    )
    f = wp.spatial_top(f6)  # force of geom[0] on geom[1], world frame
    g = contact_geom[cid]
    b0 = geom_robot_body[g[0]]
    b1 = geom_robot_body[g[1]]
    if b1 >= 0:
        wp.atomic_add(force_sum, w, b1, geom_category[g[0]], f)
    if b0 >= 0:
        wp.atomic_add(force_sum, w, b0, geom_category[g[1]], -f)


@wp.kernel
def reduce_contact_forces(
    force_sum: wp.array3d[wp.vec3],  # (N, 30, 4) in, zeroed after reading
    force_max: wp.array3d[float],  # (N, 30, 4) out: running max of the norm over the substeps
):
    w, b, c = wp.tid()
    f = wp.length(force_sum[w, b, c])
    force_max[w, b, c] = wp.max(force_max[w, b, c], f)
    force_sum[w, b, c] = wp.vec3(0.0, 0.0, 0.0)


@wp.func
def yaw_of(qw: float, qx: float, qy: float, qz: float) -> float:
    """Heading (rotation about z) of a wxyz quaternion."""
    return wp.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@wp.func
def heading_grid_point(qpos: wp.array2d[float], w: int, o: wp.vec2) -> wp.vec2:
    """World xy of the grid offset ``o`` given in world ``w``'s heading frame (robot root at qpos 0:7)."""
    yaw = yaw_of(qpos[w, 3], qpos[w, 4], qpos[w, 5], qpos[w, 6])
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec2(qpos[w, 0] + c * o[0] - s * o[1], qpos[w, 1] + s * o[0] + c * o[1])


@wp.kernel
def heightmap_ray_origins(
    qpos: wp.array2d[float],  # (N, nq) robot root at 0:7
    grid_xy: wp.array[wp.vec2],  # (R,) offsets in the heading frame
    z_top: float,
    pnt: wp.array2d[wp.vec3],  # (N, R) out
    vec: wp.array2d[wp.vec3],  # (N, R) out
):
    """Downward rays on a grid aligned with the robot's heading (yaw), starting at height ``z_top``."""
    w, r = wp.tid()
    p = heading_grid_point(qpos, w, grid_xy[r])
    pnt[w, r] = wp.vec3(p[0], p[1], z_top)
    vec[w, r] = wp.vec3(0.0, 0.0, -1.0)


@wp.kernel
def heightmap_from_hits(
    qpos: wp.array2d[float],  # (N, nq)
    dist: wp.array2d[float],  # (N, R) -1 = no hit
    z_top: float,
    heights: wp.array2d[float],  # (N, R) out: hit height minus robot base height
):
    w, r = wp.tid()
    hit_z = 0.0  # no hit: the floor plane
    if dist[w, r] >= 0.0:
        hit_z = z_top - dist[w, r]
    heights[w, r] = hit_z - qpos[w, 2]


@wp.kernel
def heightmap_from_boxes(
    qpos: wp.array2d[float],  # (N, nq) robot root at 0:7
    grid_xy: wp.array[wp.vec2],  # (R,) offsets in the heading frame
    mocap_pos: wp.array2d[wp.vec3],  # (N, nmocap)
    mocap_quat: wp.array2d[wp.quat],  # (N, nmocap) wxyz, yaw only for furniture
    geom_size: wp.array2d[wp.vec3],  # (N, ngeom) per-world half sizes
    box_mocap: wp.array[int],  # (K,) mocap id of each furniture slot
    box_geom: wp.array[int],  # (K,) geom id of each furniture slot (at its body's origin)
    heights: wp.array2d[float],  # (N, R) out: top surface height minus robot base height
):
    """What a downward ray grid sees of the floor (z = 0) and yawed furniture boxes, without casting rays."""
    w, r = wp.tid()
    p = heading_grid_point(qpos, w, grid_xy[r])
    px = p[0]
    py = p[1]
    top = float(0.0)  # noqa: UP018 (warp: a variable the loop below reassigns must be declared dynamic)
    for k in range(box_mocap.shape[0]):
        centre = mocap_pos[w, box_mocap[k]]
        q = mocap_quat[w, box_mocap[k]]  # MuJoCo's (w, x, y, z) order in the four components
        byaw = yaw_of(q[0], q[1], q[2], q[3])
        half = geom_size[w, box_geom[k]]
        dx = px - centre[0]
        dy = py - centre[1]
        lx = wp.cos(byaw) * dx + wp.sin(byaw) * dy
        ly = -wp.sin(byaw) * dx + wp.cos(byaw) * dy
        if wp.abs(lx) <= half[0] and wp.abs(ly) <= half[1]:
            top = wp.max(top, centre[2] + half[2])
    heights[w, r] = top - qpos[w, 2]
