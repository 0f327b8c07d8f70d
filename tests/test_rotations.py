"""The numpy rotation mirror agrees with the torch module under the same names; yaw helpers are consistent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chip.utils import rotations as rt
from chip.utils import rotations_np as rn


def unit_quats(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.mark.parametrize("name", ["quat_mul", "quat_conj", "quat_apply"])
def test_numpy_mirror_matches_torch(name):
    a, b = unit_quats(64, 0), unit_quats(64, 1)
    v = np.random.default_rng(2).normal(size=(64, 3))
    args = {"quat_mul": (a, b), "quat_conj": (a,), "quat_apply": (a, v)}[name]
    want = getattr(rt, name)(*(torch.as_tensor(x, dtype=torch.float64) for x in args)).numpy()
    np.testing.assert_allclose(getattr(rn, name)(*args), want, atol=1e-12)


def test_yaw_of_a_yaw_pitch_quaternion_is_the_yaw():
    yaw = np.linspace(-3.0, 3.0, 13)
    q = torch.as_tensor(rn.quat_from_yaw_pitch(yaw, 0.4))
    torch.testing.assert_close(rt.yaw_quat(q), rt.quat_from_yaw(torch.as_tensor(yaw)), atol=1e-9, rtol=0)
