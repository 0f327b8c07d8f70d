"""ONNX export (chip.export, scripts/export_onnx.py). A Stage-I expert: onnxruntime matches torch and a hand
computation (normaliser inside the graph), inputs are the observation groups, the metadata is right, and an
output it did not write is never replaced. The skill-token stack of a (tiny) Stage-III / Stage-II checkpoint:
onnxruntime equals ``SkillTokenPolicy`` token for token (argmax, guided, sampled with fixed noise), its samples
follow softmax(ℓ/T), and its metadata describes the two observation groups and the codebook."""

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
    actor = TanhMLPModel(
        dummy,
        {"actor": list(SIZES)},
        "actor",
        g1.NUM_JOINTS,
        hidden_dims=[16, 8],
        activation="elu",
        obs_normalization=True,
        distribution_cfg=dist,
    )
    width = sum(SIZES.values())
    actor.obs_normalizer._mean.copy_(torch.randn(1, width))
    actor.obs_normalizer._std.copy_(torch.rand(1, width) * 2 + 0.1)
    actor.obs_normalizer.count.fill_(100)
    config = {
        "expert": "tiny",
        "ppo": {"hidden_dims": [16, 8], "activation": "elu", "obs_normalization": True},
        "env": {"action_scale": 0.5, "decimation": 4},
    }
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
    assert list(meta["obs_schema"]) == list(SIZES) and meta["obs_schema"]["reference"] == {
        "terms": ["reference"],
        "size": 7,
    }
    assert meta["joint_names"] == list(g1.JOINT_NAMES) and meta["joint_names"][3] == "left_knee_joint"
    np.testing.assert_allclose(meta["action_scale"], 0.5 * g1.EFFORT_LIMIT / g1.KP)
    np.testing.assert_allclose(meta["default_joint_pos"], g1.DEFAULT_JOINT_POS)
    assert meta["control_rate_hz"] == pytest.approx(50.0) and meta["physics_dt_s"] == pytest.approx(0.005)
    # recorded from assets/g1/g1.xml: left_hip_pitch (7520-14) kp 40.1792 kv 2.55789, left_knee (7520-22) 99.0984 /
    # 6.3088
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
    for args, expected in (
        (["checkpoint=" + str(tmp_path / "missing.pt"), f"output={tmp_path / 'a.onnx'}"], "does not exist"),
        ([f"checkpoint={tiny_checkpoint}", f"output={foreign}"], "refusing to replace"),
        ([f"checkpoint={tiny_checkpoint}"], "field 'output' is required"),
        ([f"checkpoint={tiny_checkpoint}", "out=a.onnx"], "argument 'out=a.onnx'"),
    ):
        r = subprocess.run(
            [sys.executable, str(ROOT / "scripts" / "export_onnx.py"), *args],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=300,
        )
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


# ------------------------------------------------------------------------------------------- skill-token stack
H, P, K = 3, 5, 6  # history frames, s^prop size, codebook size


def tiny_skill_policy(seed: int):
    """A tiny SkillTokenPolicy (all six context modalities) with non-trivial s^prop normaliser statistics."""
    from chip.context import BPS, ContextSchema
    from chip.models.prior import InteractionPrior, PriorConfig
    from chip.models.student import StudentConfig, VQStudent
    from chip.models.vq import VQConfig
    from chip.policies.skill_token import SkillTokenPolicy

    torch.manual_seed(seed)
    student = VQStudent(
        StudentConfig(obs_dim=7, prop_dim=P, encoder_hidden=(8,), decoder_hidden=(8,), vq=VQConfig(n_codes=K, dim=3))
    )
    head = InteractionPrior(
        PriorConfig(prop_dim=P, history=H, n_codes=K, d_model=16, n_layers=1, n_heads=2, d_ff=32, tokenizer_hidden=16),
        ContextSchema(),
    )
    for norm in (student.prop_norm, head.prop_norm):
        norm._mean.copy_(torch.randn(1, P))
        norm._std.copy_(torch.rand(1, P) * 2 + 0.1)
        norm.count.fill_(100)
    return SkillTokenPolicy(head, student, ContextSchema(), BPS())


@pytest.fixture(scope="module")
def skill_checkpoints(tmp_path_factory) -> dict[str, Path]:
    """{"stage2": the prior, "stage3": π_φ post-trained from it (other weights)}, written by the stages' ``save``."""
    from chip.algorithms.post_training import PostTraining, PostTrainingConfig, TaskCritic, TaskCriticConfig
    from chip.context import BPS, ContextSchema
    from chip.stages.stage2 import save as save_stage2
    from chip.stages.stage3 import save as save_stage3
    from chip.utils.checkpoint import load_checkpoint

    d = tmp_path_factory.mktemp("skill")
    prior = tiny_skill_policy(0)
    proprio = {"proprio": {"terms": ["base_ang_vel", "joint_pos"], "size": P}}
    p2 = save_stage2(
        d / "s2.pt",
        prior.student,
        prior.head,
        BPS(),
        ContextSchema(),
        proprio,
        ["locomotion"],
        {"corpus": "none", "env": {"action_scale": 0.25, "decimation": 4}},
        3,
        trained_modalities=dict.fromkeys(ContextSchema().names, 1),
        trained_objects={},
    )
    critic = TaskCritic({"privileged": 2}, TaskCriticConfig(d_model=8, n_layers=1, n_heads=2, d_ff=16, head=[8]))
    pi_phi = tiny_skill_policy(9)
    alg = PostTraining(
        prior.head, critic, PostTrainingConfig(), type(prior)(pi_phi.head, prior.student, ContextSchema())
    )
    obs_schema = {
        **proprio,
        "proprio_history": {"terms": ["stored"], "size": H * P},
        "context": {"terms": ["skill_context"], "size": 1268},
    }
    p3 = save_stage3(
        d / "s3.pt",
        alg,
        load_checkpoint(p2, "chip.stage2"),
        obs_schema,
        "navigation",
        None,
        {"prior_checkpoint": str(p2), "env": {"action_scale": 0.5, "decimation": 4}},
        11,
    )
    return {"stage2": p2, "stage3": p3}


@pytest.fixture(scope="module")
def skill_graph(skill_checkpoints, tmp_path_factory) -> Path:
    from chip.export.skill_token import export_skill_token

    return export_skill_token(skill_checkpoints["stage3"], tmp_path_factory.mktemp("onnx") / "s3.onnx", commit="abc")


@pytest.fixture(scope="module")
def prior_graph(skill_checkpoints, tmp_path_factory) -> Path:
    from chip.export.skill_token import export_skill_token

    return export_skill_token(skill_checkpoints["stage2"], tmp_path_factory.mktemp("onnx") / "s2.onnx", commit="x")


def run_graph(path: Path, inputs: dict[str, np.ndarray], w: float, t: float):
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = {**inputs, "guidance_weight": np.array(w, np.float32), "temperature": np.array(t, np.float32)}
    return session.run(["actions", "tokens", "logits"], feed)


def test_skill_token_graph_equals_the_policy_token_for_token(skill_checkpoints, skill_graph):
    """Argmax (w = 0: the conditional logits; w = 2.5: ``guided_logits``) equals ``SkillTokenPolicy.act`` exactly on
    the tokens and to 1e-5 on the actions; sampling with fixed noise equals the Gumbel-max sample of the policy's
    logits by hand; the head is π_φ, not the prior; the batch is dynamic (exported with 2)."""
    from chip.export.skill_token import compare_with_torch, random_inputs
    from chip.models.prior import guided_logits
    from chip.policies.skill_token import SkillTokenPolicy

    policy = SkillTokenPolicy.from_checkpoint(skill_checkpoints["stage3"])
    prior = SkillTokenPolicy.from_checkpoint(skill_checkpoints["stage2"])
    inputs = random_inputs(policy, 33, seed=1)
    obs = {g: torch.from_numpy(inputs[g]) for g in ("proprio_history", "context")}
    hist, ctx, avail = policy.inputs(obs)
    assert 0 < int(avail.sum()) < avail.numel()  # some modalities present, some absent
    policy.temperature = 0.0
    for w in (0.0, 2.5):
        actions, tokens, logits = run_graph(skill_graph, inputs, w, 0.0)
        with torch.no_grad():
            want = guided_logits(policy.head, hist, ctx, avail, w) if w else policy.head(hist, ctx, avail, drop=False)
        np.testing.assert_allclose(logits, want.numpy(), atol=1e-5)
        np.testing.assert_array_equal(tokens, want.argmax(-1).numpy())
        policy.guidance_weight = w
        np.testing.assert_allclose(actions, policy.act(obs).numpy(), atol=1e-5)
        assert actions.shape == (33, 29) and tokens.dtype == np.int64
    with torch.no_grad():
        assert not np.allclose(run_graph(skill_graph, inputs, 0.0, 0.0)[2], prior.head(hist, ctx, avail, drop=False))
    # sampling: argmax(ℓ / T + g), g = −log(−log u), by hand in numpy on the policy's logits
    for w, t in ((0.0, 1.0), (2.5, 0.3)):
        policy.guidance_weight = w
        with torch.no_grad():
            ell = policy.logits(hist, ctx, avail).double().numpy()
        want = (ell / t - np.log(-np.log(inputs["uniform"].astype(np.float64)))).argmax(-1)
        actions, tokens, _ = run_graph(skill_graph, inputs, w, t)
        np.testing.assert_array_equal(tokens, want)
        np.testing.assert_allclose(actions, policy.decode(hist, torch.from_numpy(tokens)).numpy(), atol=1e-5)
        assert (tokens != ell.argmax(-1)).any()  # it does sample
    assert (run_graph(skill_graph, inputs, 0.0, -1.0)[1] == run_graph(skill_graph, inputs, 0.0, 0.0)[1]).all()
    r = compare_with_torch(skill_graph, policy, inputs)
    assert r["token_mismatches"] == 0 and r["max_action_diff"] <= 1e-5 and r["samples"] == 4 * 33
    one = {g: v[:1] for g, v in inputs.items()}
    np.testing.assert_array_equal(
        run_graph(skill_graph, one, 2.5, 0.3)[1], run_graph(skill_graph, inputs, 2.5, 0.3)[1][:1]
    )


def test_skill_token_samples_follow_softmax_over_temperature(skill_checkpoints, skill_graph):
    """One observation repeated 10000 times with fresh U(0, 1) noise: the graph's token frequencies are
    softmax(ℓ / T) of its own logits (within 0.02, 4σ), at two temperatures; the Gumbel transform by hand."""
    from chip.export.skill_token import gumbel_noise, random_inputs
    from chip.policies.skill_token import SkillTokenPolicy

    u = torch.tensor([np.exp(-1.0), np.exp(-np.exp(-2.0)), 0.0, 1.0])
    g = gumbel_noise(u)
    assert g[0].item() == pytest.approx(0.0, abs=1e-6) and g[1].item() == pytest.approx(2.0, abs=1e-5)
    assert torch.isfinite(g).all() and g[2] < -4 and g[3] > 16  # u = 0 and u = 1 clipped into (0, 1)
    policy = SkillTokenPolicy.from_checkpoint(skill_checkpoints["stage3"])
    one = random_inputs(policy, 1, seed=4)
    n = 10000
    rng = np.random.default_rng(5)
    inputs = {
        "proprio_history": np.repeat(one["proprio_history"], n, 0),
        "context": np.repeat(one["context"], n, 0),
        "uniform": rng.random((n, K)).astype(np.float32),
    }
    for w, t in ((0.0, 0.5), (2.5, 2.0)):
        _, tokens, logits = run_graph(skill_graph, inputs, w, t)
        p = torch.softmax(torch.from_numpy(logits[0]).double() / t, -1).numpy()
        assert p.max() < 0.9  # not a near-argmax case
        np.testing.assert_allclose(np.bincount(tokens, minlength=K) / n, p, atol=0.02)


def test_skill_token_metadata_describes_the_deployment(skill_checkpoints, skill_graph, prior_graph):
    meta = read_metadata(skill_graph)
    assert meta["kind"] == "chip.onnx.skill_token" and meta["commit"] == "abc" and meta["iteration"] == 11
    assert (
        meta["token_head"].startswith("pi_phi")
        and meta["task"] == "navigation"
        and meta["source_kind"] == "chip.stage3"
    )
    assert [i["name"] for i in meta["inputs"]] == [
        "proprio_history",
        "context",
        "guidance_weight",
        "temperature",
        "uniform",
    ]
    assert [i["shape"] for i in meta["inputs"]] == [["batch", 15], ["batch", 1268], [], [], ["batch", K]]
    assert [o["name"] for o in meta["outputs"]] == ["actions", "tokens", "logits"]
    hist, ctx = meta["obs_schema"]["proprio_history"], meta["obs_schema"]["context"]
    assert hist["size"] == 15 and hist["shape"] == [H, P] and hist["frame_terms"] == ["base_ang_vel", "joint_pos"]
    assert hist["terms"] == ["stored"]  # the checkpoint's obs_schema wins
    assert ctx["terms"] == ["skill_context"] and ctx["size"] == 1268
    # by hand from ContextSchema(): height 16x16, bps 512, prox 30x3, two goals of 10, text 384, then 6 flags
    assert [(m["name"], m["shape"], m["offset"]) for m in ctx["modalities"]] == [
        ("height", [16, 16], 0),
        ("bps", [512], 256),
        ("prox", [30, 3], 768),
        ("human_goal", [10], 858),
        ("object_goal", [10], 868),
        ("text", [384], 878),
    ]
    assert ctx["availability"]["offset"] == 1262 and ctx["availability"]["size"] == 6
    bps = torch.load(skill_checkpoints["stage3"], weights_only=True)["bps_state_dict"]["points"]  # (512, 3)
    np.testing.assert_allclose(ctx["bps"]["points"], bps.double().numpy(), rtol=0, atol=0)
    assert ctx["bps"]["cap"] == 10.0
    assert meta["n_codes"] == K and meta["codebook_size"] == K and meta["code_dim"] == 3
    assert meta["history"] == H and meta["prop_dim"] == P
    assert meta["defaults"] == {"temperature": 0.05, "guidance_weight": 0.0}
    assert meta["joint_names"] == list(g1.JOINT_NAMES)
    np.testing.assert_allclose(meta["action_scale"], 0.5 * g1.EFFORT_LIMIT / g1.KP)  # the Stage-III env's 0.5
    np.testing.assert_allclose(meta["default_joint_pos"], g1.DEFAULT_JOINT_POS)
    assert meta["control_rate_hz"] == pytest.approx(50.0) and meta["kp"][3] == pytest.approx(99.0984)
    m2 = read_metadata(prior_graph)
    assert m2["token_head"].startswith("prior") and m2["task"] is None and m2["iteration"] == 3
    assert m2["obs_schema"]["context"]["terms"] == ["skill_context"]  # not in a Stage-II obs_schema: derived
    assert m2["obs_schema"]["proprio_history"]["terms"] == ["proprio"]  # the env's: proprio with history_length
    np.testing.assert_allclose(m2["action_scale"], 0.25 * g1.EFFORT_LIMIT / g1.KP)


def test_stage2_export_is_the_prior_and_outputs_are_guarded(
    skill_checkpoints, prior_graph, skill_graph, tiny_checkpoint, tmp_path
):
    from chip.export.onnx import refuse_foreign_output
    from chip.export.skill_token import export_skill_token, random_inputs
    from chip.policies.skill_token import SkillTokenPolicy
    from chip.utils.checkpoint import CheckpointError

    prior = SkillTokenPolicy.from_checkpoint(skill_checkpoints["stage2"], temperature=0.0)
    inputs = random_inputs(prior, 17, seed=2)
    actions, _, _ = run_graph(prior_graph, inputs, 0.0, 0.0)
    np.testing.assert_allclose(
        actions, prior.act({g: torch.from_numpy(inputs[g]) for g in ("proprio_history", "context")}), atol=1e-5
    )
    foreign = tmp_path / "notes.onnx"
    foreign.write_text("someone's notes\n")
    with pytest.raises(OutputExists, match="refusing to replace"):
        export_skill_token(skill_checkpoints["stage3"], foreign)
    assert foreign.read_text() == "someone's notes\n"
    assert refuse_foreign_output(skill_graph, "chip.onnx.skill_token") == skill_graph  # an export's own: replaceable
    assert refuse_foreign_output(skill_graph) == skill_graph  # by either export
    with pytest.raises(CheckpointError, match="skill-token export reads"):
        export_skill_token(tiny_checkpoint, tmp_path / "s1.onnx")


def test_cli_exports_and_verifies_a_stage3_checkpoint(skill_checkpoints, tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "export_onnx.py"),
            f"checkpoint={skill_checkpoints['stage3']}",
            f"output={tmp_path / 's3.onnx'}",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "pi_phi (Stage III" in r.stdout and "tokens equal 1024/1024" in r.stdout, r.stdout
    assert read_metadata(tmp_path / "s3.onnx")["kind"] == "chip.onnx.skill_token"
