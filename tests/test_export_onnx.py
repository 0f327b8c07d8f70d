"""ONNX export of a Stage-I expert (chip.export.onnx, scripts/export_onnx.py): onnxruntime matches torch and a
hand computation (normaliser inside the graph), inputs are the observation groups, the metadata is right,
and an output it did not write is never replaced."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

pytest.importorskip("onnxruntime")

from chip.export.onnx import (  # noqa: E402
    ONNX_KIND,
    export_stage1,
    max_abs_difference,
    random_observations,
    read_metadata,
)
from chip.models.actor_critic import TanhMLPModel  # noqa: E402
from chip.policies import Policy  # noqa: E402
from chip.policies.policy import STAGE1_KIND  # noqa: E402
from chip.robot import g1  # noqa: E402
from chip.utils.checkpoint import OutputExists, save_checkpoint  # noqa: E402

ROOT = Path(__file__).parents[1]
SIZES = {"proprio": 5, "reference": 7, "object": 3}
COMMITTED = ROOT / "checkpoints" / "trashcan" / "policy.pt"


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A Stage-I checkpoint of a tiny actor (hidden 16, 8) with non-trivial normaliser statistics."""
    torch.manual_seed(0)
    dummy = TensorDict({g: torch.zeros(1, s) for g, s in SIZES.items()}, batch_size=[1])
    dist = {"class_name": "GaussianDistribution", "init_std": 0.25, "std_type": "scalar"}
    actor = TanhMLPModel(dummy, {"actor": list(SIZES)}, "actor", g1.NUM_JOINTS, hidden_dims=[16, 8],
                         activation="elu", obs_normalization=True, distribution_cfg=dist)  # fmt: skip
    width = sum(SIZES.values())
    actor.obs_normalizer._mean.copy_(torch.randn(1, width))
    actor.obs_normalizer._std.copy_(torch.rand(1, width) * 2 + 0.1)
    actor.obs_normalizer.count.fill_(100)
    config = {"expert": "tiny", "ppo": {"hidden_dims": [16, 8], "activation": "elu", "obs_normalization": True},
              "env": {"action_scale": 0.5, "decimation": 4}}  # fmt: skip
    schema = {g: {"terms": [g], "size": s} for g, s in SIZES.items()} | {"privileged": {"terms": ["p"], "size": 4}}
    state = {"actor_state_dict": actor.state_dict(), "obs_schema": schema, "policy_only": True}
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "policy.pt", state, config, STAGE1_KIND, 7)


def hand_actions(ckpt_path: Path, obs: dict[str, np.ndarray]) -> np.ndarray:
    """The actor by hand in numpy: cat → (x − μ)/(σ + ε) → Linear/ELU ×2 → Linear → tanh."""
    sd = {k: v.double().numpy() for k, v in torch.load(ckpt_path, weights_only=True)["actor_state_dict"].items()}
    x = np.concatenate([obs[g] for g in SIZES], axis=-1).astype(np.float64)
    x = (x - sd["obs_normalizer._mean"]) / (sd["obs_normalizer._std"] + 1e-2)  # rsl-rl's eps
    elu = lambda z: np.where(z > 0, z, np.expm1(z))  # noqa: E731
    for i in (0, 2):
        x = elu(x @ sd[f"mlp.{i}.weight"].T + sd[f"mlp.{i}.bias"])
    return np.tanh(x @ sd["mlp.4.weight"].T + sd["mlp.4.bias"])


def test_onnx_matches_torch_and_hand_computation(tiny_checkpoint, tmp_path):
    import onnxruntime as ort

    out = export_stage1(tiny_checkpoint, tmp_path / "tiny.onnx", commit="abc123")
    policy = Policy.from_checkpoint(tiny_checkpoint)
    obs = random_observations(policy, 33, seed=1)
    assert max_abs_difference(out, policy, obs) <= 1e-5
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [(i.name, i.shape[1]) for i in session.get_inputs()] == list(SIZES.items())  # groups, actor order
    assert [o.name for o in session.get_outputs()] == ["actions"]
    (actions,) = session.run(None, obs)  # (33, 29): the batch is dynamic (exported with batch 2)
    assert actions.shape == (33, 29)
    np.testing.assert_allclose(actions, hand_actions(tiny_checkpoint, obs), atol=1e-5)
    (one,) = session.run(None, {g: v[:1] for g, v in obs.items()})
    np.testing.assert_allclose(one, actions[:1], atol=1e-6)


def test_metadata_describes_the_deployment(tiny_checkpoint, tmp_path):
    meta = read_metadata(export_stage1(tiny_checkpoint, tmp_path / "tiny.onnx", commit="abc123"))
    assert meta["kind"] == ONNX_KIND and meta["commit"] == "abc123" and meta["expert"] == "tiny"
    assert meta["iteration"] == 7
    assert meta["inputs"] == [{"name": g, "size": s} for g, s in SIZES.items()]
    assert list(meta["obs_schema"]) == list(SIZES) and meta["obs_schema"]["reference"] == {"terms": ["reference"], "size": 7}
    assert meta["joint_names"] == list(g1.JOINT_NAMES) and meta["joint_names"][3] == "left_knee_joint"
    np.testing.assert_allclose(meta["action_scale"], 0.5 * g1.EFFORT_LIMIT / g1.KP)
    np.testing.assert_allclose(meta["default_joint_pos"], g1.DEFAULT_JOINT_POS)
    assert meta["control_rate_hz"] == pytest.approx(50.0) and meta["physics_dt_s"] == pytest.approx(0.005)
    # recorded from assets/g1/g1.xml: left_hip_pitch (7520-14) kp 40.1792 kv 2.55789, left_knee (7520-22) 99.0984 / 6.3088
    assert meta["kp"][0] == pytest.approx(40.1792) and meta["kd"][0] == pytest.approx(2.55789)
    assert meta["kp"][3] == pytest.approx(99.0984) and meta["kd"][3] == pytest.approx(6.3088)
    assert len(meta["kd"]) == 29 and meta["effort_limit"][3] == pytest.approx(139.0)


def test_refuses_to_replace_a_file_it_did_not_write(tiny_checkpoint, tmp_path):
    foreign = tmp_path / "model.onnx"
    foreign.write_text("someone's notes\n")
    with pytest.raises(OutputExists, match="refusing to replace"):
        export_stage1(tiny_checkpoint, foreign)
    assert foreign.read_text() == "someone's notes\n"
    with pytest.raises(OutputExists, match=r"ending in \.onnx"):
        export_stage1(tiny_checkpoint, tmp_path / "model.pt")
    ours = export_stage1(tiny_checkpoint, tmp_path / "ours.onnx", commit="a")
    export_stage1(tiny_checkpoint, ours, commit="b")  # its own earlier export: replaced
    assert read_metadata(ours)["commit"] == "b"


def test_cli_errors_are_one_line(tiny_checkpoint, tmp_path):
    foreign = tmp_path / "x.onnx"
    foreign.write_bytes(b"\x00\x01")
    for args, expected in ((["checkpoint=" + str(tmp_path / "missing.pt"), f"output={tmp_path / 'a.onnx'}"], "does not exist"),
                           ([f"checkpoint={tiny_checkpoint}", f"output={foreign}"], "refusing to replace"),
                           ([f"checkpoint={tiny_checkpoint}"], "field 'output' is required"),
                           ([f"checkpoint={tiny_checkpoint}", "out=a.onnx"], "argument 'out=a.onnx'")):  # fmt: skip
        r = subprocess.run([sys.executable, str(ROOT / "scripts" / "export_onnx.py"), *args], capture_output=True,
                           text=True, cwd=ROOT, timeout=300)  # fmt: skip
        assert r.returncode == 1, r.stderr
        assert r.stderr.strip().count("\n") == 0 and r.stderr.startswith("error: ") and expected in r.stderr, r.stderr
    assert foreign.read_bytes() == b"\x00\x01"


@pytest.mark.skipif(not COMMITTED.is_file(), reason="no committed checkpoints/trashcan/policy.pt")
def test_committed_trashcan_expert_exports_exactly(tmp_path):
    out = export_stage1(COMMITTED, tmp_path / "trashcan.onnx", commit="test")
    policy = Policy.from_checkpoint(COMMITTED)
    assert max_abs_difference(out, policy, random_observations(policy, 64, seed=2)) <= 1e-5
    meta = read_metadata(out)
    assert [i["name"] for i in meta["inputs"]] == ["proprio", "reference", "object"]
    assert [i["size"] for i in meta["inputs"]] == [96, 239, 22]  # recorded from the checkpoint's obs_schema
    assert meta["action_scale"][3] == pytest.approx(139.0 / 99.0984, rel=1e-4)  # knee: 1 x tau_max / kp
