"""Stage-II CLI end to end on CPU: two tiny random experts → one distillation run → checkpoint → eval report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from cli import run_script as cli
from hydra import compose, initialize_config_dir

from chip import CONFIGS_DIR, REPO_ROOT
from chip.envs.tracking.config import TrackingEnvConfig
from chip.envs.tracking.env import TrackingEnv
from chip.motion.library import MotionLibrary
from chip.motion.split import is_heldout
from chip.motion.synthetic import write_synthetic_corpus
from chip.stages import run
from chip.stages.config import register_configs
from chip.stages.stage1 import make_runner
from chip.stages.stage2 import CHECKPOINT_KIND
from chip.utils.checkpoint import load_checkpoint
from chip.utils.config import ConfigError

register_configs()
EXPERTS = ("locomotion", "trashcan")
TINY = [
    "num_envs=4",
    "max_iterations=2",
    "device=cpu",
    "save_interval=1",
    "distill.num_steps_per_env=4",
    "distill.minibatch_size=16",
    "distill.num_learning_epochs=1",
    "distill.teacher_forcing_iterations=2",
    "student.encoder_hidden=[32]",
    "student.decoder_hidden=[32]",
    "student.n_codes=8",
    "student.code_dim=8",
    "prior.d_model=32",
    "prior.n_layers=1",
    "prior.n_heads=2",
    "prior.d_ff=64",
    "prior.tokenizer_hidden=32",
]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    return write_synthetic_corpus(tmp_path_factory.mktemp("corpus"), EXPERTS, 2, 1.0)


@pytest.fixture(scope="module")
def experts(corpus, tmp_path_factory) -> Path:
    """``DIR/<expert>/policy.pt`` of two freshly built (random, untrained) tiny Stage-I actors, written by Stage I's
    own runner (``make_runner`` + ``ChipRunner.write_checkpoint``, as a training run writes them)."""
    root = tmp_path_factory.mktemp("experts")
    for i, name in enumerate(EXPERTS):
        overrides = [
            "stage=1",
            f"expert={name}",
            f"corpus={corpus}",
            "num_envs=2",
            "device=cpu",
            f"seed={i}",
            "ppo.hidden_dims=[16]",
            "ppo.minibatch_size=2",
        ]
        with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
            cfg = compose(config_name="train", overrides=overrides)
        runner = make_runner(cfg, "cpu", None, None)
        runner.write_checkpoint(root / name / "model_0.pt", 0, runner.checkpoint_state())
        (root / name / "model_0.pt").unlink()  # the teachers' directory holds policy.pt only (Stage II reads it)
    return root


def test_distillation_iteration_writes_checkpoint_that_eval_loads(corpus, experts, tmp_path):
    run_dir = tmp_path / "run"
    out = cli(
        "train.py",
        "stage=2",
        f"experts={experts}",
        f"corpus={corpus}",
        f"run_dir={run_dir}",
        *TINY,
        "heldout_fraction=0.5",
    )
    assert out.returncode == 0, out.stderr[-3000:]
    held = sorted(n for n in MotionLibrary(corpus, progress=False).clip_names if is_heldout(n, 0.5))
    assert held, "the synthetic corpus should hold some clips out at 0.5"
    assert f"clips={4 - len(held)} " in out.stdout  # distillation saw only the training clips
    ckpt = load_checkpoint(run_dir / "model_1.pt", CHECKPOINT_KIND)  # weights_only
    assert ckpt["teachers"] == list(EXPERTS) and ckpt["iteration"] == 1
    # the synthetic corpus holds no text embeddings: no text modality (docs/stage2.md, "context semantics")
    assert ckpt["context_schema"]["names"] == ["height", "bps", "prox", "human_goal", "object_goal"]
    assert ckpt["text_trained"] is False
    assert ckpt["bps_state_dict"]["points"].shape == (512, 3)
    assert int(ckpt["student_state_dict"]["quantizer.initialized"]) == 1  # the student was trained
    assert list(run_dir.glob("events.out.tfevents*")), "no TensorBoard log"
    check_policies_load(run_dir / "model_1.pt", corpus)

    report_path = tmp_path / "eval.json"
    out = cli(
        "eval.py",
        "stage=2",
        f"checkpoint={run_dir / 'model_1.pt'}",
        "device=cpu",
        "num_envs=4",
        "horizon_s=1.0",
        "accuracy_steps=3",
        "prior_horizon_s=1.0",
        f"output={report_path}",
    )
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(report_path.read_text())
    assert report["kind"] == "chip.eval.stage2"  # what lets a later eval replace this report (and nothing else)
    cats = {"locomotion", "trashcan"}  # the synthetic corpus's categories of the two experts
    assert set(report["tracking"]["student_vs_teacher"]) == set(report["tracking"]["teacher"])
    for who in ("student", "teacher"):
        assert cats <= set(report["tracking"][who]), report["tracking"][who].keys()
        for row in report["tracking"][who].values():
            assert 0.0 <= row["success_rate"] <= 1.0 and 0.0 <= row["mpjpe_m"] < 5.0
    assert [e["clip"] for e in report["student_episodes"]] == [e["clip"] for e in report["teacher_episodes"]]
    assert report["prior_accuracy_clips"]["split"] == "heldout"
    assert sorted(report["prior_accuracy_clips"]["clips"]) == held
    acc = report["prior_accuracy"]
    for key in ("all/top1", "all/top5", "none/top1", "only_object_goal/top5", "only_bps/top1"):
        assert 0.0 <= acc[key] <= 1.0, key
    assert "only_height/top1" not in acc  # locomotion and trashcan clips have no scene: height is never available
    assert acc["all/top5"] >= acc["all/top1"]
    alone = report["prior_alone"]
    assert 0.0 <= alone["fall_rate"] <= 1.0 and alone["mean_steps"] > 0
    assert alone["goal_envs_human"] + alone["goal_envs_object"] <= alone["num_envs"]
    for kind in ("human", "object"):
        d = alone[f"goal_distance_{kind}_m"]
        assert (d is None) == (alone[f"goal_envs_{kind}"] == 0) and (d is None or 0.0 <= d < 50.0)


def test_goal_distance_by_goal_kind():
    from types import SimpleNamespace

    from chip.context.observe import GOAL_HUMAN, GOAL_NONE, GOAL_OBJECT
    from chip.envs.tracking.context import ClipContext

    body = torch.zeros(3, 30, 3)
    body[:, 0] = torch.tensor([[1.0, 2.0, 0.8], [0.0, 0.0, 0.8], [5.0, 5.0, 0.8]])
    objects = torch.tensor([[[9.0, 9.0, 9.0]], [[1.0, 0.0, 0.5]], [[0.0, 0.0, 0.0]]])  # (N, M=1, 3)
    env = SimpleNamespace(
        sim=SimpleNamespace(body_pos_w=body, object_pos_w=objects),
        num_objects=1,
        command=SimpleNamespace(to_obs_slots=lambda x: x),
    )
    ctx = SimpleNamespace(
        env=env,
        goal_kind=torch.tensor([GOAL_HUMAN, GOAL_OBJECT, GOAL_NONE]),
        goal_target=torch.tensor([[4.0, 6.0, 0.0], [1.0, 2.0, 2.0], [0.0, 0.0, 0.0]]),
    )
    d = ClipContext.goal_distance(ctx)
    assert torch.allclose(d[:2], torch.tensor([5.0, 2.5])) and torch.isnan(d[2])  # 3-4-5 planar; |(0,2,1.5)|


def test_missing_expert_is_a_clear_error(corpus, experts, tmp_path):
    cfg = compose_stage2(
        f"experts={experts}", f"corpus={corpus}", "teachers=[locomotion,woodchair]", f"run_dir={tmp_path / 'r'}", *TINY
    )
    with pytest.raises(FileNotFoundError, match=r"woodchair/policy\.pt"):
        run(cfg, "train")
    out = cli("train.py", "stage=2", f"experts={tmp_path / 'empty'}", f"corpus={corpus}", *TINY, full_error=False)
    assert out.returncode == 1 and "error: no expert checkpoints in" in out.stderr.splitlines()[-1]


def test_history_restarts_on_episode_end():
    from chip.envs.history import push_frame

    hist = torch.arange(6.0).view(2, 3, 1)  # (N=2, H=3, P=1)
    new = push_frame(hist, torch.tensor([[10.0], [20.0]]), torch.ones(2, dtype=torch.bool), torch.tensor([False, True]))
    assert new[0, :, 0].tolist() == [1.0, 2.0, 10.0]  # shifted, newest last
    assert new[1, :, 0].tolist() == [20.0, 20.0, 20.0]  # episode start: the first frame repeated


def compose_stage2(*overrides: str):
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return compose(config_name="train_stage2", overrides=["stage=2", *overrides])


def test_resume_continues_models_optimizer_and_iteration(corpus, experts, tmp_path):
    r1, r2 = tmp_path / "r1", tmp_path / "r2"
    base = [f"experts={experts}", f"corpus={corpus}", *TINY]
    run(compose_stage2(*base, f"run_dir={r1}"), "train")
    first = load_checkpoint(r1 / "model_1.pt", CHECKPOINT_KIND)
    assert first["optimizer_state_dict"]["state"], "the optimizer state is saved for resume"
    no_sizes = [a for a in base if not a.startswith(("student.", "prior."))]  # a resume takes the checkpoint's
    run(compose_stage2(*no_sizes, f"resume={r1 / 'model_1.pt'}", f"run_dir={r2}", "max_iterations=1"), "train")
    second = load_checkpoint(r2 / "model_2.pt", CHECKPOINT_KIND)
    assert second["iteration"] == 2 and not (r2 / "model_0.pt").exists()
    steps = lambda c: max(int(s["step"]) for s in c["optimizer_state_dict"]["state"].values())  # noqa: E731
    assert steps(second) > steps(first)  # AdamW continued (a fresh optimizer would restart its step count)
    assert torch.equal(second["bps_state_dict"]["points"], first["bps_state_dict"]["points"])  # same BPS set
    wrong = compose_stage2(*base, f"resume={r1 / 'model_1.pt'}", "teachers=[trashcan]", f"run_dir={tmp_path / 'x'}")
    with pytest.raises(Exception, match="teachers=.*distils"):
        run(wrong, "train")
    resized = compose_stage2(*base, f"resume={r1 / 'model_1.pt'}", "student.n_codes=16", f"run_dir={tmp_path / 'y'}")
    with pytest.raises(ConfigError, match=r"student.n_codes=16 but .*model_1.pt was trained with student.n_codes=8"):
        run(resized, "train")  # the run would keep 8 codes and record 16
    recorded = yaml.safe_load((r2 / "config.yaml").read_text())
    assert recorded["student"]["n_codes"] == 8 and recorded["prior"]["d_model"] == 32  # what ran, not the defaults


def test_sigterm_saves_the_last_finished_iteration(corpus, experts, tmp_path):
    import re
    import signal

    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(REPO_ROOT / "scripts" / "train.py"),
        "stage=2",
        f"experts={experts}",
        f"corpus={corpus}",
        f"run_dir={run_dir}",
        *TINY,
        "max_iterations=100000",
        "save_interval=100000",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=REPO_ROOT)
    buf = ""
    while not re.search(r"\[stage2\] it [1-9]\d*/", buf):  # the report line of a finished iteration
        ch = proc.stdout.read(1)
        assert ch, buf[-3000:]
        buf += ch
    proc.send_signal(signal.SIGTERM)
    rest = proc.stdout.read()  # (communicate() would skip what the text wrapper already buffered)
    proc.wait(timeout=600)
    assert proc.returncode == 143, (buf + rest)[-3000:]
    m = re.search(r"saved (\S+model_(\d+)\.pt)", rest)
    assert m, (buf + rest)[-3000:]
    assert load_checkpoint(m.group(1), CHECKPOINT_KIND)["iteration"] == int(m.group(2))
    finished = [int(i) for i in re.findall(r"\[stage2\] it \d+/\d+ \(iteration (\d+)\)", buf + rest)]
    assert int(m.group(2)) == max(finished)  # the last finished iteration, not the one before it
    assert not (run_dir / ".lock").exists()
    assert (run_dir / "config.yaml").is_file() and (run_dir / "config_history.yaml").is_file()


def check_policies_load(path: Path, corpus: Path) -> None:
    """Policy interfaces of a Stage-II checkpoint, built without an env, act on a live env's observations: the
    student on the actor groups, the prior (a ``SkillTokenPolicy`` with the prior as head) on the prior's groups."""
    from chip.envs.tracking.env import ACTOR_GROUPS
    from chip.policies.skill import StudentPolicy
    from chip.policies.skill_token import SkillTokenPolicy

    student = StudentPolicy.from_checkpoint(path)
    prior = SkillTokenPolicy.from_checkpoint(path, temperature=0.0)
    assert list(student.obs_groups) == list(ACTOR_GROUPS)  # the env's actor groups, in its order
    env = TrackingEnv(
        TrackingEnvConfig(),
        MotionLibrary(corpus, progress=False),
        num_envs=2,
        context=(prior.schema, prior.bps, 2.0),
        history=prior.history,
    )
    obs = env.get_observations()
    action = student.act(obs)
    assert action.shape == (2, env.num_actions) and torch.isfinite(action).all()
    hist, ctx, avail = prior.inputs(obs)
    torch.testing.assert_close(hist[:, -1], obs["proprio"])  # the history's newest frame is the current s^prop
    codes = prior.logits(hist, ctx, avail).argmax(-1)  # temperature 0 = the mode
    torch.testing.assert_close(prior.act(obs), prior.student.decode(obs["proprio"], codes))
    with pytest.raises(Exception, match="chip.stage2"):
        StudentPolicy.from_checkpoint(Path(REPO_ROOT) / "checkpoints" / "trashcan" / "policy.pt")


def test_student_vs_teacher_ratios_by_hand():
    from chip.eval.distillation import student_vs_teacher

    row = lambda s, m: {"success_rate": s, "mpjpe_m": m}  # noqa: E731
    tracking = {
        "teacher": {"all": row(0.8, 0.05), "trashcan": row(0.0, 0.04), "box": row(1.0, 0.04)},
        "student": {"all": row(0.72, 0.06), "trashcan": row(0.5, 0.04), "box": row(0.95, 0.05)},
    }
    r = student_vs_teacher(tracking)
    assert r["all"] == {"success_ratio": pytest.approx(0.9), "mpjpe_ratio": pytest.approx(1.2), "meets_goal": True}
    assert r["trashcan"]["success_ratio"] is None and not r["trashcan"]["meets_goal"]  # teacher never succeeds
    assert r["box"]["success_ratio"] == pytest.approx(0.95) and not r["box"]["meets_goal"]  # MPJPE 1.25x
