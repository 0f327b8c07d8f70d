"""chip.context: BPS, proximity, goal tensor, object shapes, tokenizers (CPU, pure torch)."""

from __future__ import annotations

import math

import pytest
import torch

from chip.context import (
    BPS,
    ContextSchema,
    ContextTokenizer,
    ObjectShapes,
    human_goal,
    object_goal,
    proximity,
)
from chip.context.shapes import SPHERE
from chip.utils.rotations import quat_from_yaw, quat_mul, quat_to_matrix


def random_quat(n: int, g: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=g)
    return q / q.norm(dim=-1, keepdim=True)


def sphere_shapes(radius: float) -> ObjectShapes:
    """One object: a sphere at the object origin; samples on a Fibonacci sphere."""
    n = 4000
    i = torch.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5**0.5) * i
    pts = torch.stack((torch.sqrt(1 - z * z) * torch.cos(phi), torch.sqrt(1 - z * z) * torch.sin(phi), z), -1)
    return ObjectShapes(
        kind=torch.tensor([[SPHERE]]),
        size=torch.tensor([[[radius, 0.0, 0.0]]]),
        pos=torch.zeros(1, 1, 3),
        quat=torch.tensor([[[1.0, 0, 0, 0]]]),
        samples=radius * pts.unsqueeze(0),
    )


def test_bps_points_fixed_by_seed_in_unit_ball_and_saved():
    a, b, c = BPS(seed=3), BPS(seed=3), BPS(seed=4)
    assert a.points.shape == (512, 3)
    assert torch.equal(a.points, b.points) and not torch.equal(a.points, c.points)
    assert float(a.points.norm(dim=-1).max()) <= 1.0
    assert float(a.points.norm(dim=-1).median()) > 0.7  # uniform in the ball, not on a shell or at the centre
    assert torch.equal(a.state_dict()["points"], a.points)


def test_bps_of_sphere_matches_analytic_distance():
    g = torch.Generator().manual_seed(0)
    n, r = 6, 0.3
    bps, shapes = BPS(), sphere_shapes(r)
    root_pos, root_quat = torch.randn(n, 3, generator=g), random_quat(n, g)
    obj_pos, obj_quat = root_pos + 0.5 * torch.randn(n, 3, generator=g), random_quat(n, g)
    world = root_pos.unsqueeze(1) + torch.einsum("nij,pj->npi", quat_to_matrix(root_quat), bps.points)  # (n, P, 3)
    want = ((world - obj_pos.unsqueeze(1)).norm(dim=-1) - r).abs()  # (n, P)
    got = bps.from_shapes(root_pos, root_quat, shapes, torch.zeros(n, dtype=torch.long), obj_pos, obj_quat)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
    samples = shapes.world_samples(torch.zeros(n, dtype=torch.long), obj_pos, obj_quat)
    sampled = bps.from_samples(root_pos, root_quat, samples)
    assert float((sampled - want).abs().max()) < 0.02  # 4000 samples on a 0.3 m sphere: spacing ≈ 1.7 cm
    assert bool((sampled >= want - 1e-5).all())  # a sampled surface is never closer than the true one
    far = bps.from_shapes(root_pos, root_quat, shapes, torch.zeros(n, dtype=torch.long), obj_pos + 50.0, obj_quat)
    assert torch.equal(far, torch.full_like(far, 10.0))
    none = bps.from_shapes(root_pos, root_quat, shapes, torch.full((n,), -1), obj_pos, obj_quat)
    assert torch.equal(none, torch.full_like(none, 10.0))


def test_bps_uses_each_envs_active_object():
    from chip.assets.objects import get_object

    assets = [get_object("trashcan"), get_object("largetable")]
    both, table = ObjectShapes.from_assets(assets), ObjectShapes.from_assets(assets[1:])
    g = torch.Generator().manual_seed(1)
    root_pos, root_quat = torch.randn(2, 3, generator=g), random_quat(2, g)
    obj_pos, obj_quat = root_pos + 0.3, random_quat(2, g)
    bps = BPS()
    got = bps.from_shapes(root_pos, root_quat, both, torch.tensor([1, 0]), obj_pos, obj_quat)
    want = bps.from_shapes(root_pos[:1], root_quat[:1], table, torch.tensor([0]), obj_pos[:1], obj_quat[:1])
    torch.testing.assert_close(got[:1], want)
    assert not torch.allclose(got[1:], want)


def test_shapes_from_assets_sdf_is_zero_on_sampled_surface():
    from chip.assets.objects import get_object

    names = ("box", "trashcan", "plasticbox", "largetable", "woodchair")
    shapes = ObjectShapes.from_assets([get_object(n) for n in names], n_samples=256)
    active = torch.arange(len(names))
    d = shapes.surface_distance(active, shapes.samples)  # (O, 256)
    assert float(d.max()) < 1e-5
    off = shapes.surface_distance(active, shapes.samples + torch.tensor([0.0, 0.0, 5.0]))
    assert float(off.min()) > 3.0


def test_prox_of_a_known_point():
    body = torch.tensor([[[0.0, 0.0, 1.0], [10.0, 0.0, 1.0]]])  # (1, 2, 3): one near, one far body
    samples = torch.tensor([[[0.5, 0.0, 1.0], [0.9, 0.0, 1.0], [0.5, 3.0, 1.0]]])  # nearest to body 0: (0.5, 0, 1)
    tilt = torch.tensor([[math.cos(0.2), math.sin(0.2), 0.0, 0.0]])  # roll must not matter: heading frame
    root_quat = quat_mul(quat_from_yaw(torch.tensor([math.pi / 2])), tilt)  # facing +y
    got = proximity(body, root_quat, samples)  # (1, 2, 3)
    want = torch.tensor([0.0, -1.0, 0.0]) * math.exp(-5 * 0.5)  # +x world = −y in a frame facing +y
    torch.testing.assert_close(got[0, 0], want, atol=1e-4, rtol=0)
    assert float(got[0, 1].norm()) < 1e-15  # 9.1 m away: exp(-45.5)


def test_goal_tensor_layout():
    root_pos, root_quat = torch.tensor([[1.0, 1.0, 0.8]]), quat_from_yaw(torch.tensor([math.pi / 2]))
    h = human_goal(root_pos, root_quat, torch.tensor([[1.0, 11.0]]))  # 10 m straight ahead → clipped to 4 m
    torch.testing.assert_close(h, torch.tensor([[4.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]]), atol=1e-5, rtol=0)
    o = object_goal(root_pos, root_quat, torch.tensor([[2.0, 1.0, 0.3]]))  # 1 m to the right, 0.5 m lower
    torch.testing.assert_close(o[0, :3], torch.tensor([0.0, -1.0, -0.5]), atol=1e-6, rtol=0)
    assert not o[0, 3:].any() and not h[0, 1:].any()  # the paper's padding: zeros, no kind flag


def test_tokens_of_absent_modalities_are_flagged_and_finite():
    schema = ContextSchema()
    tok = ContextTokenizer(schema, d_model=16, hidden=16)
    b = 3
    ctx = {n: torch.randn(b, *schema.shape(n)) for n in schema.names if n != "text"}  # text not given at all
    avail = torch.ones(b, len(schema.names), dtype=torch.bool)
    avail[0, schema.index("bps")] = False
    ctx["bps"][0] = torch.nan  # an absent modality's placeholder may be anything
    tokens, present = tok(ctx, avail)
    assert tokens.shape == (b, len(schema.names), 16) and torch.isfinite(tokens).all()
    want = avail.clone()
    want[:, schema.index("text")] = False
    assert torch.equal(present, want)
    tokens.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in tok.parameters() if p.grad is not None)


def test_prox_covers_every_g1_body_without_padding():
    from chip.robot.g1 import BODY_NAMES

    assert ContextSchema().prox == (len(BODY_NAMES), 3) == (30, 3)
    assert ContextSchema().dim("prox") == 90


def test_schema_travels_in_state_dict():
    tok = ContextTokenizer(ContextSchema(), d_model=8, hidden=8)
    state = tok.state_dict()
    ContextTokenizer(ContextSchema(), d_model=8, hidden=8).load_state_dict(state)
    reordered = ContextSchema(
        names=("bps", "height", "prox", "human_goal", "object_goal", "text")
    )  # same parameters, other δ order
    other = ContextTokenizer(reordered, d_model=8, hidden=8)
    with pytest.raises(ValueError, match="schema mismatch"):
        other.load_state_dict(state)
    assert ContextSchema.from_dict(ContextSchema().to_dict()) == ContextSchema()
