"""Shared, session-scoped fixtures: few models, compiled once (warp compiles kernels per model shape)."""

from __future__ import annotations

import mujoco
import pytest

from chip.sim import WarpSimulator, WorldConfig, build_world


class UnitBox:
    """A 0.4 m, 3 kg box: a test-local object asset independent of chip.assets."""

    name = "testbox"
    rest_height = 0.2
    half = 0.2

    def add_to_body(self, spec: mujoco.MjSpec, body: mujoco.MjsBody, prefix: str) -> None:
        geom = body.add_geom(name=prefix + "box")
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = [self.half] * 3
        geom.mass = 3.0


@pytest.fixture(scope="session")
def test_world():
    """Robot + floor + one test box + 4 furniture slots: the sim tests' single model."""
    return build_world(WorldConfig(objects=("testbox",), scene_boxes=4), object_assets={"testbox": UnitBox()})


@pytest.fixture(scope="session")
def sim3(test_world):
    """Three worlds of ``test_world`` on warp's CPU device (tests reset it to what they need)."""
    return WarpSimulator(test_world, num_worlds=3, device="cpu")
