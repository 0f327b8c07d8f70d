"""scripts/inspect_skills.py and chip/eval/skills.py: codebook statistics against hand computations, the token
decoded from the stand keyframe, the run's logged history read back exactly, the CLI end to end on a tiny Stage-II
checkpoint built from the model classes (CPU, C MuJoCo), and one-line refusals (Stage-I checkpoint, missing file)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest
import torch
from PIL import Image

from chip.envs.stand import stand_env
from chip.eval import skills
from chip.models.vq import EMAQuantizer, VQConfig
from chip.robot import g1

ROOT = Path(__file__).parents[1]
_spec = importlib.util.spec_from_file_location("inspect_skills", ROOT / "scripts" / "inspect_skills.py")
inspect_skills = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(inspect_skills)

TEACHERS = ("locomotion", "trashcan")
K = 8


# ------------------------------------------------------------------------------------------- statistics
def test_perplexity_and_usage_match_hand_computed_values():
    assert skills.perplexity(torch.tensor([5, 5, 5, 0, 0])) == pytest.approx(3.0)  # uniform over 3 codes
    assert skills.perplexity(torch.tensor([0, 7, 0, 0])) == pytest.approx(1.0)  # one code
    h = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    assert skills.perplexity(torch.tensor([3, 1])) == pytest.approx(math.exp(h))  # 1.7548
    assert skills.perplexity(torch.zeros(4, dtype=torch.long)) is None  # no samples: undefined, not 0 or 1
    # the quantiser's own batch perplexity (chip.models.vq) is the same number on the same assignment
    vq = EMAQuantizer(VQConfig(n_codes=4, dim=2)).eval()
    vq.codebook.copy_(torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]]))
    z = torch.tensor([[0.1, 0.0], [9.9, 0.2], [0.0, 9.8], [0.2, 0.1], [0.0, 0.3], [9.7, 0.0]])  # codes 0 1 2 0 0 1
    counts = skills.code_counts(vq(z).codes, 4)
    assert counts.tolist() == [3, 2, 1, 0]
    assert skills.perplexity(counts) == pytest.approx(float(vq(z).perplexity), rel=1e-5)
    u = skills.usage_summary(counts, top=2)
    assert (u["samples"], u["codes_used"], u["usage_fraction"], u["num_dead_codes"]) == (6, 3, 0.75, 1)
    assert u["top_codes"] == [{"code": 0, "share": 0.5}, {"code": 1, "share": pytest.approx(1 / 3)}]
    assert u["perplexity_fraction"] == pytest.approx(u["perplexity"] / 4)


def test_dead_codes_on_a_crafted_assignment():
    counts = skills.code_counts(torch.tensor([0, 0, 2, 5, 5, 5]), 8)
    assert counts.tolist() == [2, 0, 1, 0, 0, 3, 0, 0]
    assert skills.dead_codes(counts) == [1, 3, 4, 6, 7]
    assert skills.usage_summary(counts)["num_dead_codes"] == 5
    with pytest.raises(ValueError, match=r"\[0, 8\)"):
        skills.code_counts(torch.tensor([8]), 8)


def test_histograms_per_category_and_per_modality_on_a_crafted_batch():
    codes = torch.tensor([0, 1, 1, 2, 3, 3, 3])
    category = torch.tensor([0, 0, 3, 3, 3, 0, 6])  # locomotion, trashcan, woodchair (CATEGORY_TABLE ids)
    names = ["locomotion", "box_transport", "scene", "trashcan", "plasticbox", "largetable", "woodchair"]
    by_cat = skills.histograms_by_group(codes, category, names, 4)
    assert {n: c.tolist() for n, c in by_cat.items()} == {
        "locomotion": [1, 1, 0, 1],
        "trashcan": [0, 1, 1, 1],
        "woodchair": [0, 0, 0, 1],
    }
    avail = torch.tensor(
        [[1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 0]], dtype=torch.bool
    )
    by_mod = skills.histograms_by_modality(codes, avail, ["height", "bps", "text"], 4)
    assert {n: c.tolist() for n, c in by_mod.items()} == {
        "height": [1, 1, 0, 1],
        "bps": [0, 2, 0, 2],
        skills.NO_CONTEXT: [0, 0, 1, 1],
    }  # text never present: left out


def test_ema_usage_counts_the_codes_restarted_at_the_last_update():
    ema = torch.tensor([1.0, 3.0, 1.0, 2.0, 1.0000001])  # codes 0 and 2 restarted (N_k := threshold exactly)
    e = skills.ema_usage(ema, 1.0)
    assert e["restarted_last_update"] == 2 and e["restarted_codes"] == [0, 2]
    p = ema.double() / ema.double().sum()
    assert e["ema_perplexity"] == pytest.approx(math.exp(-(p * p.log()).sum()))


def test_round_robin_covers_the_categories_evenly():
    order = skills.round_robin(torch.tensor([0, 0, 0, 3, 3, 5]))
    assert order.tolist() == [0, 3, 5, 1, 4, 2]


def test_history_is_read_back_exactly_from_tensorboard(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    assert skills.tensorboard_history(tmp_path) is None  # no event file
    w = SummaryWriter(str(tmp_path))
    for it in range(4):
        w.add_scalar("Stage2/perplexity", 8.0 - it, it)
        w.add_scalar("Stage2/codes_used", 8.0 - 2 * it, it)
        w.add_scalar("Stage2/bc", 1.0, it)
        w.add_scalar("Stage2/restarted_codes", [3.0, 0.0, 1.0, 0.0][it], it)
    w.close()
    h = skills.tensorboard_history(tmp_path)
    # only the codebook tags (active_codes not logged)
    assert set(h) == {"Stage2/perplexity", "Stage2/codes_used", "Stage2/restarted_codes"}
    assert h["Stage2/restarted_codes"]["values"] == [3.0, 0.0, 1.0, 0.0]
    assert h["Stage2/perplexity"] == {"steps": [0, 1, 2, 3], "values": [8.0, 7.0, 6.0, 5.0]}
    assert h["Stage2/codes_used"]["values"] == [8.0, 6.0, 4.0, 2.0]


def test_token_motion_on_a_crafted_rollout():
    t, n = 3, 2
    body = torch.zeros(t + 1, n, 30, 3)
    body[..., 2] = 0.75
    body[-1, 0, 0] = torch.tensor([0.3, 0.4, 0.75])  # world 0: 0.5 m planar
    body[2, 1, 0, 2] = 0.2  # world 1 drops below the fall height once
    quat = torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(t + 1, n, 1)
    quat[-1, 0] = torch.tensor([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])  # +90° yaw
    rollout = {
        "body_pos": body,
        "root_quat": quat,
        "joint_vel": torch.full((t, n, 29), -2.0),
        "actions": torch.full((t, n, 29), 0.5),
        "failed": torch.tensor([False, False]),
    }
    m = skills.token_motion(rollout, 0.02, fall_height=0.4)
    assert m[0]["displacement_xy_m"] == pytest.approx(0.5) and m[0]["heading_change_rad"] == pytest.approx(math.pi / 2)
    assert not m[0]["fell"] and m[1]["fell"] and m[1]["min_pelvis_height_m"] == pytest.approx(0.2)
    assert m[0]["mean_joint_speed_rad_s"] == 2.0 and m[0]["mean_abs_action"] == 0.5
    assert m[0]["duration_s"] == pytest.approx(0.06)


# ------------------------------------------------------------------------------------------- a tiny Stage-II run
@pytest.fixture(scope="module")
def stage2_run(tmp_path_factory):
    """run/model_0.pt and run/model_1.pt of tiny models (K = 8) on a 4-clip synthetic corpus, the codebook
    initialised and EMA-updated on real o^E; TensorBoard events with known codebook values."""
    from torch.utils.tensorboard import SummaryWriter

    from chip.context import BPS
    from chip.envs.tracking.config import TrackingEnvConfig
    from chip.envs.tracking.context import context_schema
    from chip.envs.tracking.env import TrackingEnv
    from chip.models.prior import InteractionPrior, PriorConfig
    from chip.models.student import StudentConfig, VQStudent
    from chip.motion.synthetic import write_synthetic_corpus
    from chip.policies.skill import student_input
    from chip.stages import stage2

    root = tmp_path_factory.mktemp("skills")
    corpus = write_synthetic_corpus(root / "corpus", TEACHERS, 2, 0.4)  # 0.4 s clips: they end within the rollout
    lib = stage2.load_mixed_library(str(corpus), TEACHERS, "cpu")
    schema, bps = context_schema(lib), BPS(seed=0)
    env = TrackingEnv(
        TrackingEnvConfig(sim_backend="mujoco"),
        lib,
        num_envs=4,
        device="cpu",
        context=(schema, bps, 2.0),
        history=PriorConfig().history,
    )  # the Stage-II env's groups
    obs = env.get_observations()
    o_e, prop = student_input(obs), obs["proprio"]
    torch.manual_seed(0)
    student = VQStudent(
        StudentConfig(
            obs_dim=o_e.shape[-1],
            prop_dim=prop.shape[-1],
            encoder_hidden=(32,),
            decoder_hidden=(32,),
            vq=VQConfig(n_codes=K, dim=8),
        )
    )
    prior = InteractionPrior(
        PriorConfig(
            prop_dim=prop.shape[-1], n_codes=K, d_model=32, n_layers=1, n_heads=2, d_ff=64, tokenizer_hidden=32
        ),
        schema,
    )
    run = root / "run"
    config = {
        "corpus": str(corpus),
        "env": {"sim_backend": "auto"},
        "teachers": list(TEACHERS),
        "human_goal_horizon_s": 2.0,
        "experts": "unused",
    }
    student.train()
    for it in range(2):
        for _ in range(3):  # training-mode passes: k-means++ init, EMA updates
            student.loss(
                o_e.repeat(4, 1) + 0.3 * torch.randn(16, o_e.shape[-1]), prop.repeat(4, 1), torch.zeros(16, 29)
            )
        stage2.save(
            run / f"model_{it}.pt",
            student.eval(),
            prior.eval(),
            bps,
            schema,
            env.obs_schema,
            TEACHERS,
            config,
            it,
            trained_modalities=dict.fromkeys(schema.names, 1),
            trained_objects={},
        )
        student.train()
    w = SummaryWriter(str(run))
    for it, (ppl, used) in enumerate([(7.5, 8.0), (5.25, 6.0)]):
        w.add_scalar("Stage2/perplexity", ppl, it)
        w.add_scalar("Stage2/codes_used", used, it)
        w.add_scalar("Stage2/active_codes", 8.0, it)
    w.close()
    return run


def test_decoding_a_token_starts_from_the_stand_and_holds_that_token(stage2_run):
    from chip.policies.skill import load_stage2_models as load_models
    from chip.utils.checkpoint import load_checkpoint

    student = load_models(load_checkpoint(stage2_run / "model_1.pt", "chip.stage2"), "cpu")[0]
    tokens = torch.tensor([5, 2, 7])
    env = stand_env({"action_scale": 1.0}, 3, 0.1)
    steps = []
    rollout = skills.decode_from_stand(env, student, tokens, 5, capture=steps.append)
    assert steps == [0, 1, 2, 3, 4, 5]
    assert rollout["prop"].shape == (5, 3, 96) and rollout["body_pos"].shape == (6, 3, 30, 3)
    stand = torch.zeros(96)
    stand[2] = -1.0  # s^prop at the stand keyframe at rest: gravity straight down, no offset, velocity or action
    assert torch.allclose(rollout["prop"][0], stand.expand(3, -1), atol=1e-5)
    assert torch.allclose(
        rollout["body_pos"][0, :, 0], torch.tensor(g1.STAND_ROOT_POS, dtype=torch.float32).expand(3, 3)
    )
    for t in range(5):  # every step's action is D_ψ(s^prop_t, e_token) of that world's own token
        assert torch.allclose(rollout["actions"][t], student.decode(rollout["prop"][t], tokens), atol=1e-6)
    assert not torch.allclose(rollout["actions"][0, 0], rollout["actions"][0, 1])  # tokens 5 and 2 differ


def test_cli_end_to_end_on_a_tiny_checkpoint(stage2_run, tmp_path, capsys):
    out_dir = tmp_path / "skills"
    argv = [
        f"checkpoint={stage2_run / 'model_1.pt'}",
        f"out_dir={out_dir}",
        "clips=0",
        "steps=25",
        "num_envs=3",
        "num_tokens=3",
        "decode_s=0.2",
        "frames=3",
        "render=false",
    ]
    assert inspect_skills.main(argv) == 0
    printed = capsys.readouterr().out
    report = json.loads((out_dir / "skills.json").read_text())
    assert report["kind"] == "chip.eval.skills" and report["iteration"] == 1 and report["codebook"]["n_codes"] == K
    assert f"written to {out_dir}/" in printed and len(printed.splitlines()) <= 20  # one screen

    # samples: 4 clips (all; 2 waves of 3 envs, the second padded by repeating its one clip) x 25 steps, each clip
    # restarted from its start when it ends (0.4 s = 20 steps), not at a clip and time the env's reset samples
    ro = report["rollout"]
    assert (ro["num_clips"], ro["samples"], ro["sim_backend"]) == (4, 100, "MujocoSimulator")
    assert list(ro["samples_per_clip"].values()) == [25] * 4 and ro["clips"] == list(ro["samples_per_clip"])
    student = report["usage"]["student"]
    counts = torch.tensor(student["counts"])
    assert int(counts.sum()) == 100 and student["num_dead_codes"] == K - int((counts > 0).sum())
    assert student["dead_codes"] == (counts == 0).nonzero().flatten().tolist()
    assert student["perplexity"] == pytest.approx(skills.perplexity(counts))
    assert int(torch.tensor(report["usage"]["prior"]["counts"]).sum()) == 100
    # the categories partition the samples; in the synthetic corpus locomotion clips carry the human goal and
    # trashcan clips the object goal (chip.envs.tracking.context.ClipContext), so those histograms coincide
    cats, mods = report["by_category"], report["by_modality"]
    assert set(cats) == {"locomotion", "trashcan"} and cats["locomotion"]["samples"] == 50
    assert (
        torch.tensor(cats["locomotion"]["counts"]) + torch.tensor(cats["trashcan"]["counts"])
    ).tolist() == counts.tolist()
    assert mods["human_goal"]["counts"] == cats["locomotion"]["counts"]
    assert mods["object_goal"]["counts"] == cats["trashcan"]["counts"] == mods["bps"]["counts"]

    # over training: the logged values exactly, and one EMA row per checkpoint beside it
    hist = report["training_history"]
    assert hist["available"] and hist["tags"]["Stage2/perplexity"] == {"steps": [0, 1], "values": [7.5, 5.25]}
    assert [c["iteration"] for c in hist["checkpoints"]] == [0, 1]

    # the inspected tokens: the 3 most used, each decoded for 0.2 s (10 steps) from the stand
    dec = report["decoded_tokens"]
    assert [t["token"] for t in dec["tokens"]] == [e["code"] for e in student["top_codes"][:3]]
    assert dec["duration_s"] == pytest.approx(0.2) and dec["frame_times_s"] == pytest.approx([0.0, 0.1, 0.2])
    assert not dec["rendered"] and dec["render_note"] == "render=false"
    for name in (
        "usage",
        "tokens_by_category",
        "tokens_by_modality",
        "prior_tokens_by_modality",
        "training_history",
        "token_rollouts",
    ):
        assert Image.open(report["figures"][name]).size[0] > 300, name
    assert "token_contact_sheet" not in report["figures"]

    # a second run into the same out_dir replaces its own output; a foreign directory is refused
    assert inspect_skills.main([*argv, "prior=false"]) == 0
    assert "prior" not in json.loads((out_dir / "skills.json").read_text())["usage"]
    assert not (out_dir / "prior_tokens_by_modality.png").exists()  # the previous run's figure went with it
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert inspect_skills.main([*argv[:1], f"out_dir={foreign}", "render=false"]) == 1
    assert "not an inspect_skills output" in capsys.readouterr().err


def test_cli_without_logs_says_so(stage2_run, tmp_path, capsys):
    import shutil

    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(stage2_run / "model_1.pt", lone / "model_1.pt")
    argv = [
        f"checkpoint={lone / 'model_1.pt'}",
        "clips=2",
        "steps=2",
        "num_envs=2",
        "num_tokens=1",
        "decode_s=0.04",
        "frames=2",
        "render=false",
        "prior=false",
    ]
    assert inspect_skills.main(argv) == 0
    printed = capsys.readouterr().out
    report = json.loads((lone / "skills_model_1" / "skills.json").read_text())
    assert not report["training_history"]["available"] and report["training_history"]["tags"] == {}
    assert "over training: not available" in printed and "no TensorBoard events" in printed


@pytest.mark.parametrize("case", ["stage1", "missing", "bad_arg", "bad_token"])
def test_cli_refusals_are_one_line(case, stage2_run, tmp_path, capsys):
    argv = {
        "stage1": [f"checkpoint={ROOT / 'checkpoints' / 'trashcan' / 'policy.pt'}"],
        "missing": [f"checkpoint={stage2_run / 'model_9.pt'}"],
        "bad_arg": [f"checkpoint={stage2_run / 'model_1.pt'}", "steps=-3"],
        "bad_token": [
            f"checkpoint={stage2_run / 'model_1.pt'}",
            f"out_dir={tmp_path / 'o'}",
            "tokens=3,8",
            "render=false",
        ],
    }[case]
    assert inspect_skills.main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    expect = {
        "stage1": "is a Stage-I expert (kind 'chip.stage1'); inspect_skills reads a Stage-II checkpoint",
        "missing": "model_9.pt not found; checkpoints in",
        "bad_arg": "field 'steps': expected an integer >= 1",
        "bad_token": "codes [8] outside [0, 8)",
    }[case]
    assert expect in err[0]
