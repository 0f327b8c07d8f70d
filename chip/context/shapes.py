"""Object surfaces in torch: a table of O object assets (analytic primitives and surface samples, object frame),
queried per env for its *active* object. Shared by BPS and proximity.

Primitive sizes follow MuJoCo (as ``chip.assets.primitives``): box = 3 half-extents, cylinder / capsule =
(radius, half-height) along local z, sphere = (radius,). Unused primitive slots have kind 0 (``NONE``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from chip.utils.rotations import quat_apply, quat_apply_inv

NONE, BOX, CYLINDER, CAPSULE, SPHERE = 0, 1, 2, 3, 4
KIND_IDS = {"box": BOX, "cylinder": CYLINDER, "capsule": CAPSULE, "sphere": SPHERE}


def primitive_sdf(kind: torch.Tensor, size: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Signed distance (...,) of primitive-frame points p (..., 3); kind (...,), size (..., 3) broadcast to p."""
    box_q = p.abs() - size
    box = box_q.clamp(min=0).norm(dim=-1) + box_q.amax(-1).clamp(max=0)
    r, h = size[..., 0], size[..., 1]
    cyl_q = torch.stack((p[..., :2].norm(dim=-1) - r, p[..., 2].abs() - h), -1)
    cyl = cyl_q.clamp(min=0).norm(dim=-1) + cyl_q.amax(-1).clamp(max=0)
    axis = torch.zeros_like(p)
    axis[..., 2] = torch.minimum(torch.maximum(p[..., 2], -h), h)
    cap = (p - axis).norm(dim=-1) - r
    sph = p.norm(dim=-1) - r
    out = torch.where(kind == BOX, box, torch.where(kind == CYLINDER, cyl, torch.where(kind == CAPSULE, cap, sph)))
    return torch.where(kind == NONE, torch.full_like(out, torch.inf), out)


def nearest(query: torch.Tensor, points: torch.Tensor, chunk: int = 512) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest of ``points`` (B, S, 3) to each query (B, P, 3): distance (B, P), index (B, P).

    Chunked over B so the (chunk, P, S) distance matrix bounds memory.
    """
    d, i = zip(*(torch.cdist(q, s).min(-1) for q, s in zip(query.split(chunk), points.split(chunk))))
    return torch.cat(d), torch.cat(i)


def to_frame(pos: torch.Tensor, quat: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """World points (B, P, 3) into the frame with pose (pos (B, 3), quat (B, 4)): R(q)ᵀ (p − pos)."""
    return quat_apply_inv(quat.unsqueeze(1).expand(pts.shape[:-1] + (4,)), pts - pos.unsqueeze(1))


def from_frame(pos: torch.Tensor, quat: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Frame points (B, P, 3) into the world: pos + R(q) p."""
    return pos.unsqueeze(1) + quat_apply(quat.unsqueeze(1).expand(pts.shape[:-1] + (4,)), pts)


@dataclass
class ObjectShapes:
    """O object assets: primitives (O, M) and surface samples (O, S, 3), all in the object frame."""

    kind: torch.Tensor  # (O, M) long
    size: torch.Tensor  # (O, M, 3)
    pos: torch.Tensor  # (O, M, 3)
    quat: torch.Tensor  # (O, M, 4) wxyz
    samples: torch.Tensor  # (O, S, 3)

    @classmethod
    def from_assets(cls, assets, n_samples: int = 256, seed: int = 0) -> ObjectShapes:
        """From objects with ``.primitives`` (kind, size, pos, quat) and ``.surface_points(n, seed)``
        (``chip.assets.objects.ObjectAsset`` fits); object order = ``assets`` order."""
        m = max(len(a.primitives) for a in assets)
        kind = torch.zeros(len(assets), m, dtype=torch.long)
        size, pos = torch.zeros(len(assets), m, 3), torch.zeros(len(assets), m, 3)
        quat = torch.zeros(len(assets), m, 4)
        quat[..., 0] = 1.0
        for o, a in enumerate(assets):
            for j, p in enumerate(a.primitives):
                kind[o, j] = KIND_IDS[p.kind]
                size[o, j, : len(p.size)] = torch.tensor(p.size, dtype=torch.float32)
                pos[o, j], quat[o, j] = torch.tensor(p.pos), torch.tensor(p.quat)
        samples = torch.stack([torch.as_tensor(a.surface_points(n_samples, seed), dtype=torch.float32) for a in assets])
        return cls(kind, size, pos, quat, samples)

    def to(self, device) -> ObjectShapes:
        return ObjectShapes(*(t.to(device) for t in (self.kind, self.size, self.pos, self.quat, self.samples)))

    def surface_distance(self, active: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        """Unsigned distance (B, P) of object-frame points pts (B, P, 3) to the surface of object ``active`` (B,).

        |union SDF|: exact outside the object and inside a single primitive; inside overlapping primitives it
        is the depth in the deepest one.
        """
        kind, size = self.kind[active].unsqueeze(2), self.size[active].unsqueeze(2)  # (B, M, 1), (B, M, 1, 3)
        q = self.quat[active].unsqueeze(2).expand(-1, -1, pts.shape[1], -1)  # (B, M, P, 4)
        local = quat_apply_inv(q, pts.unsqueeze(1) - self.pos[active].unsqueeze(2))  # (B, M, P, 3)
        return primitive_sdf(kind, size, local).amin(1).abs()

    def world_samples(self, active: torch.Tensor, obj_pos: torch.Tensor, obj_quat: torch.Tensor) -> torch.Tensor:
        """Surface samples (B, S, 3) of each env's active object at its world pose."""
        return from_frame(obj_pos, obj_quat, self.samples[active])
