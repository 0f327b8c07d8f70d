"""ContextObserver: env state → context inputs and δ, checked against hand-computed values (CPU, tiny)."""

from __future__ import annotations

import math

import torch

from chip.context.bps import BPS
from chip.context.observe import GOAL_HUMAN, GOAL_NONE, GOAL_OBJECT, ContextObserver
from chip.context.schema import ContextSchema
from chip.context.shapes import SPHERE, ObjectShapes
from chip.utils.rotations import quat_from_yaw

R = 0.25  # sphere radius


def sphere() -> ObjectShapes:
    i = torch.arange(2000) + 0.5
    z = 1 - 2 * i / 2000
    phi = math.pi * (1 + 5**0.5) * i
    pts = torch.stack((torch.sqrt(1 - z * z) * torch.cos(phi), torch.sqrt(1 - z * z) * torch.sin(phi), z), -1)
    return ObjectShapes(
        torch.tensor([[SPHERE]]),
        torch.tensor([[[R, 0.0, 0.0]]]),
        torch.zeros(1, 1, 3),
        torch.tensor([[[1.0, 0, 0, 0]]]),
        R * pts.unsqueeze(0),
    )


def test_availability_and_values_per_env():
    schema = ContextSchema()
    obs = ContextObserver(schema, BPS(n_points=512), sphere())
    n = 3
    root_pos = torch.tensor([[0.0, 0, 0.8], [1.0, 0, 0.8], [0.0, 2.0, 0.8]])
    root_quat = quat_from_yaw(torch.tensor([0.0, math.pi / 2, 0.0]))
    body_pos = root_pos[:, None, :] + torch.zeros(n, 30, 3)
    body_pos[0, 5] = torch.tensor([1.0, 0.0, 0.8])  # body 5 of env 0: 0.25 m in front of the sphere's surface
    obj_pos = torch.tensor([[1.5, 0.0, 0.8], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    text = torch.zeros(n, 384)
    text[2, 0] = 1.0
    ctx, avail = obs(
        root_pos,
        root_quat,
        body_pos,
        heightmap=torch.ones(n, 16, 16),
        height_valid=torch.tensor([True, False, True]),
        object_index=torch.tensor([0, -1, -1]),
        object_pos=obj_pos,
        object_quat=torch.tensor([[1.0, 0, 0, 0]] * n),
        goal_kind=torch.tensor([GOAL_NONE, GOAL_HUMAN, GOAL_OBJECT]),
        goal_target=torch.tensor([[0.0, 0, 0], [2.0, 3.0, 0.0], [1.0, 2.0, 1.0]]),
        text=text,
    )
    names = list(schema.names)
    assert avail.tolist() == [
        [name in ("height", "bps", "prox") for name in names],
        [name == "human_goal" for name in names],
        [name in ("height", "object_goal", "text") for name in names],
    ]
    # unavailable inputs are zero
    assert ctx["height"][1].abs().max() == 0 and ctx["bps"][1:].abs().max() == 0 and ctx["text"][0].abs().max() == 0
    # prox of body 5 (0.25 m from the sphere surface, straight ahead in a yaw-0 heading): (1, 0, 0) · exp(-5 · 0.25)
    # (sampled surface, ~2 cm spacing: the direction is exact to ~0.08 rad, the distance to ~1 mm)
    torch.testing.assert_close(ctx["prox"][0, 5], torch.tensor([math.exp(-1.25), 0.0, 0.0]), atol=0.03, rtol=0)
    assert abs(float(ctx["prox"][0, 5].norm()) - math.exp(-1.25)) < 2e-3
    # BPS point at the root: distance to the sphere surface 1.5 − R (the basis is centred on the root)
    d_root = obs.bps.from_shapes(
        root_pos[:1], root_quat[:1], obs.shapes, torch.tensor([0]), obj_pos[:1], torch.tensor([[1.0, 0, 0, 0]])
    )
    torch.testing.assert_close(ctx["bps"][0], d_root[0])
    # human goal of env 1 (at x = 1, yaw 90°): target +3 m in y = straight ahead, +1 m in x = 1 m to its right
    torch.testing.assert_close(ctx["human_goal"][1, :3], torch.tensor([3.0, -1.0, 0.0]), atol=1e-5, rtol=0)
    # object goal of env 2: 3-D displacement and the kind flag
    torch.testing.assert_close(ctx["object_goal"][2, :3], torch.tensor([1.0, 0.0, 0.2]), atol=1e-5, rtol=0)
    assert not ctx["object_goal"][2, 3:].any() and not ctx["human_goal"][1, 2:].any()
    assert not ctx["human_goal"][2].any() and not ctx["object_goal"][1].any()  # the other goal is absent: zero
