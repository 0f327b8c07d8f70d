"""Stage-III CLI end to end on CPU: a tiny Stage-II checkpoint (random tiny student + prior, written by Stage II's
``save``) → ``train.py stage=3 task=navigation`` (4 envs, 2 iterations) → ``eval.py stage=3 task=compositional``
JSON + markdown; the pretrained-prior-only evaluation; clear errors. One warp model shape for every task."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from cli import run_script as cli

from chip.context import BPS, ContextSchema
from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent
from chip.models.vq import VQConfig
from chip.stages.stage2 import save as save_stage2
from chip.stages.stage3 import CHECKPOINT_KIND
from chip.utils.checkpoint import load_checkpoint

ROOMS = "env.scenes=[room_000,room_001]"
TINY = [
    "num_envs=4",
    "max_iterations=2",
    "device=cpu",
    ROOMS,
    "env.pool_points=256",
    "env.text=false",
    "post_training.num_steps_per_env=4",
    "post_training.minibatch_size=8",
    "critic.d_model=16",
    "critic.n_heads=2",
    "critic.d_ff=32",
    "critic.head=[16]",
]


def tiny_stage2_checkpoint(directory: Path) -> Path:
    """A Stage-II checkpoint of a random tiny student (K = 8) and prior (s^prop = 96, H = 2) in ``directory``."""
    torch.manual_seed(0)
    schema = ContextSchema()
    student = VQStudent(
        StudentConfig(
            obs_dim=20, prop_dim=96, encoder_hidden=(16,), decoder_hidden=(16,), vq=VQConfig(n_codes=8, dim=4)
        )
    )
    prior = InteractionPrior(
        PriorConfig(prop_dim=96, history=2, n_codes=8, d_model=16, n_layers=1, n_heads=2, d_ff=32, tokenizer_hidden=16),
        schema,
    )
    directory.mkdir(parents=True, exist_ok=True)
    return save_stage2(
        directory / "model_0.pt",
        student,
        prior,
        BPS(),
        schema,
        {"proprio": {"terms": ["proprio"], "size": 96}},
        ["locomotion"],
        {"corpus": "none"},
        0,
        **all_trained(schema),
    )


def all_trained(schema: ContextSchema) -> dict:
    """``trained_modalities`` / ``trained_objects`` of a prior that saw every modality and object category."""
    from chip.motion.categories import CATEGORY_OBJECT

    return {"trained_modalities": dict.fromkeys(schema.names, 1), "trained_objects": dict.fromkeys(CATEGORY_OBJECT, 1)}


@pytest.fixture(scope="module")
def stage2_checkpoint(tmp_path_factory) -> Path:
    return tiny_stage2_checkpoint(tmp_path_factory.mktemp("stage2"))


def test_train_navigation_then_eval_compositional(stage2_checkpoint, tmp_path):
    run_dir = tmp_path / "run"
    out = cli(
        "train.py", "stage=3", "task=navigation", f"prior_checkpoint={stage2_checkpoint}", f"run_dir={run_dir}", *TINY
    )
    assert out.returncode == 0, out.stderr[-3000:]
    ckpt = load_checkpoint(run_dir / "model_1.pt", CHECKPOINT_KIND)  # weights_only
    s2 = load_checkpoint(stage2_checkpoint, "chip.stage2")
    assert ckpt["task"] == "navigation" and ckpt["iteration"] == 1
    assert ckpt["obs_schema"]["proprio"]["size"] == 96 and ckpt["prompts"] is None
    moved = [
        k
        for k, v in ckpt["policy_state_dict"].items()
        if torch.is_tensor(v) and not torch.equal(v, s2["prior_state_dict"][k])
    ]
    assert moved, "π_φ did not change"
    assert all(
        torch.equal(v, s2["prior_state_dict"][k]) for k, v in ckpt["prior_state_dict"].items() if torch.is_tensor(v)
    )  # the frozen reference
    assert list(run_dir.glob("events.out.tfevents*")), "no TensorBoard log"

    report_path = tmp_path / "eval.json"
    out = cli(
        "eval.py",
        "stage=3",
        "task=compositional",
        f"checkpoint={run_dir / 'model_1.pt'}",
        "device=cpu",
        "num_envs=4",
        "num_episodes=4",
        "scenes=[room_000,room_001]",
        f"output={report_path}",
    )
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(report_path.read_text())
    s = report["summary"]
    assert report["task"] == "compositional" and s["episodes"] == 4 and report["episode_length_s"] == 25.0
    assert 0 <= s["succ_pct"] <= 100 and 0 <= s["fail_pct"] <= 100 and 0 <= s["coll"] <= 1 and s["dist_m"] >= 0
    assert {e["scene"] for e in report["episodes"]} == {"room_000", "room_001"}  # rooms round-robin
    assert all(e["steps"] >= 1 for e in report["episodes"])
    assert "| Compositional: Succ. ↑ | Dist. ↓ | Coll. ↓ | Fail. ↓ |" in report_path.with_suffix(".md").read_text()


def test_pretrained_prior_only_and_clear_errors(stage2_checkpoint, tmp_path):
    from hydra import compose, initialize_config_dir

    from chip import CONFIGS_DIR
    from chip.stages import run
    from chip.stages.stage3_config import register_stage3_configs
    from chip.utils.config import ConfigError

    register_stage3_configs()
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        cfg = compose(
            config_name="eval_stage3",
            overrides=[
                "stage=3",
                "task=relocation",
                f"prior_checkpoint={stage2_checkpoint}",
                "device=cpu",
                "num_envs=2",
                "num_episodes=2",
                "scenes=[room_001]",
                "text=false",
                f"output={tmp_path / 'prior.json'}",
            ],
        )
        report = run(cfg, "eval")
        assert report["label"] == "Pretrained prior only" and report["summary"]["episodes"] == 2
        assert report["episode_length_s"] == 15.0
        with pytest.raises(ConfigError, match="needs prior_checkpoint=PATH"):
            run(compose(config_name="train_stage3", overrides=["stage=3"]), "train")
        with pytest.raises(Exception, match="Could not find 'task/swim'"):  # the Hydra group lists the tasks
            compose(config_name="train_stage3", overrides=["stage=3", "task=swim", "prior_checkpoint=x.pt"])


def test_sigterm_saves_the_last_finished_iteration_and_resume_continues(stage2_checkpoint, tmp_path):
    import os
    import re
    import signal
    import subprocess
    import sys

    import yaml

    from chip import REPO_ROOT

    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(REPO_ROOT / "scripts" / "train.py"),
        "stage=3",
        "task=navigation",
        f"prior_checkpoint={stage2_checkpoint}",
        f"run_dir={run_dir}",
        *TINY,
        "max_iterations=100000",
        "save_interval=100000",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=REPO_ROOT)
    buf = ""
    while not re.search(r"\[stage3\] it [1-9]\d*/", buf):  # the report line of a finished iteration
        ch = proc.stdout.read(1)
        assert ch, buf[-3000:]
        buf += ch
    assert "[stage3] device=cpu (requested) · sim backend=" in buf and "num_envs=4 (requested)" in buf
    proc.send_signal(signal.SIGTERM)
    rest = proc.stdout.read()  # (communicate() would skip what the text wrapper already buffered)
    proc.wait(timeout=600)
    assert re.search(r"\[stage3\] it 1/100000 \(iteration 0\) · [\d.]+ s/it · ETA \d+:\d\d:\d\d · ", buf + rest)
    assert proc.returncode == 143, (buf + rest)[-3000:]
    m = re.search(r"saved (\S+model_(\d+)\.pt)", rest)
    assert m, (buf + rest)[-3000:]
    it = int(m.group(2))
    finished = [int(i) for i in re.findall(r"\[stage3\] it \d+/\d+ \(iteration (\d+)\)", buf + rest)]
    assert it == max(finished) and load_checkpoint(m.group(1), CHECKPOINT_KIND)["iteration"] == it
    assert (run_dir / "config.yaml").is_file() and not (run_dir / ".lock").exists()

    out = cli("train.py", "stage=3", "task=navigation", f"resume={m.group(1)}", *TINY, "max_iterations=1")
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"resumed {m.group(1)} at iteration {it + 1}" in out.stdout
    resumed = load_checkpoint(run_dir / f"model_{it + 1}.pt", CHECKPOINT_KIND)
    first = load_checkpoint(m.group(1), CHECKPOINT_KIND)
    steps = lambda c: max(int(s["step"]) for s in c["optimizer_state_dict"]["state"].values())  # noqa: E731
    assert resumed["iteration"] == it + 1 and steps(resumed) > steps(first)  # AdamW continued
    history = yaml.safe_load((run_dir / "config_history.yaml").read_text())
    assert [h["start_iteration"] for h in history] == [0, it + 1] and history[1]["resumed_from"] == m.group(1)


def test_content_hash_refuses_a_modified_checkpoint(stage2_checkpoint, tmp_path):
    from chip.utils.checkpoint import CheckpointError

    ckpt = load_checkpoint(stage2_checkpoint, "chip.stage2")  # written with a hash: verified
    assert len(ckpt["content_sha256"]) == 64
    key = next(k for k, v in ckpt["prior_state_dict"].items() if torch.is_tensor(v) and v.is_floating_point())
    ckpt["prior_state_dict"][key].view(-1)[0] += 1e-3  # one value changed after writing
    bad = tmp_path / "model_0.pt"
    torch.save(ckpt, bad)
    with pytest.raises(CheckpointError, match=r"model_0\.pt: content does not match its sha256"):
        load_checkpoint(bad, "chip.stage2")
    out = cli("eval.py", "stage=3", "task=navigation", f"prior_checkpoint={bad}", "device=cpu", full_error=False)
    assert out.returncode == 1 and "content does not match" in out.stderr.splitlines()[-1]


def test_literal_eval_task_means_stage3_and_names_what_to_pass():
    out = cli("eval.py", "task=compositional", "device=cpu", full_error=False)
    assert out.returncode == 1, out.stderr[-2000:]
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("error: eval.py stage=3 task=compositional needs checkpoint=PATH"), last
    assert "checkpoints/stage3/compositional/policy.pt" in last


def test_runs_and_reports_never_replace_what_they_did_not_write(stage2_checkpoint, tmp_path):
    """Issue 22: a fresh run into a run_dir holding a run is refused; an eval ``output=`` at a file this command did
    not write (a checkpoint) is refused before the rollout and left intact; ``output=x.md`` writes the table to
    x.md and the JSON (with its ``kind``) to x.json, and a rerun replaces its own files."""
    import shutil

    from hydra import compose, initialize_config_dir

    from chip import CONFIGS_DIR
    from chip.stages import run
    from chip.stages.stage3 import MD_MARKER, REPORT_KIND
    from chip.stages.stage3_config import register_stage3_configs
    from chip.utils.checkpoint import OutputExists

    register_stage3_configs()
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.yaml").write_text("stage: 3\n")
    base = ["stage=3", "device=cpu", "num_envs=2", "num_episodes=2", "scenes=[room_001]", "text=false"]
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        with pytest.raises(OutputExists, match="already holds a run"):
            run(
                compose(
                    config_name="train_stage3",
                    overrides=["stage=3", f"prior_checkpoint={stage2_checkpoint}", f"run_dir={run_dir}", *TINY],
                ),
                "train",
            )
        assert sorted(p.name for p in run_dir.iterdir()) == ["config.yaml"]  # nothing written into it
        victim = shutil.copy(stage2_checkpoint, tmp_path / "victim.pt")
        before = Path(victim).read_bytes()
        with pytest.raises(OutputExists, match="refusing to replace it"):
            run(
                compose(
                    config_name="eval_stage3",
                    overrides=[*base, f"prior_checkpoint={stage2_checkpoint}", f"output={victim}"],
                ),
                "eval",
            )
        assert Path(victim).read_bytes() == before
        md = tmp_path / "table.md"
        for _ in range(2):  # the second run replaces the files the first one wrote
            run(
                compose(
                    config_name="eval_stage3",
                    overrides=[*base, f"prior_checkpoint={stage2_checkpoint}", f"output={md}"],
                ),
                "eval",
            )
            assert json.loads(md.with_suffix(".json").read_text())["kind"] == REPORT_KIND
            assert md.read_text().startswith(MD_MARKER) and "| Method | Compositional:" in md.read_text()
        notes = tmp_path / "notes.md"
        notes.write_text("# my notes\n")
        with pytest.raises(OutputExists, match="not a table this command wrote"):
            run(
                compose(
                    config_name="eval_stage3",
                    overrides=[*base, f"prior_checkpoint={stage2_checkpoint}", f"output={notes.with_suffix('.json')}"],
                ),
                "eval",
            )
        assert notes.read_text() == "# my notes\n"


def test_a_stage3_run_landing_between_the_check_and_the_lock_is_not_overwritten(
    stage2_checkpoint, tmp_path, monkeypatch
):
    """Two fresh Stage-III runs into one run_dir: the one that takes the lock second re-checks under it."""
    from hydra import compose, initialize_config_dir

    import chip.stages.stage3 as stage3
    from chip import CONFIGS_DIR
    from chip.stages import run
    from chip.stages.stage3_config import register_stage3_configs
    from chip.utils.checkpoint import OutputExists, refuse_existing_run

    register_stage3_configs()
    run_dir, calls = tmp_path / "run", []

    def racing_check(d, *a, **k):  # the unlocked check passes, then the other run writes its model_0.pt
        calls.append(d)
        refuse_existing_run(d, *a, **k)
        if len(calls) == 1:
            Path(d).mkdir(parents=True, exist_ok=True)
            (Path(d) / "model_0.pt").write_bytes(b"the other run's checkpoint")

    monkeypatch.setattr(stage3, "refuse_existing_run", racing_check)
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        with pytest.raises(OutputExists, match="already holds a run"):
            run(
                compose(
                    config_name="train_stage3",
                    overrides=["stage=3", f"prior_checkpoint={stage2_checkpoint}", f"run_dir={run_dir}", *TINY],
                ),
                "train",
            )
    assert (run_dir / "model_0.pt").read_bytes() == b"the other run's checkpoint" and len(calls) == 2


def test_eval_task_cfg_is_defaults_then_the_checkpoint_then_the_command_line(stage2_checkpoint, tmp_path):
    """``eval.py task=T checkpoint=…``: the task's defaults < the checkpoint's saved ``task_cfg`` <
    ``task_cfg.x=`` (the task's node holds only what is set, so its defaults never override the checkpoint);
    an unknown ``task_cfg`` field is refused by the composition (the node has the typed config's fields)."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import ConfigCompositionException

    from chip import CONFIGS_DIR
    from chip.stages import run
    from chip.stages.stage3_config import register_stage3_configs

    register_stage3_configs()
    run_dir = tmp_path / "run"
    base = ["stage=3", "task=navigation", "device=cpu", "num_envs=2", "num_episodes=2", "scenes=[room_000]"]
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        train = [o for o in TINY if not o.startswith("max_iterations")] + ["max_iterations=1"]
        run(
            compose(
                config_name="train_stage3",
                overrides=[
                    "stage=3",
                    f"prior_checkpoint={stage2_checkpoint}",
                    f"run_dir={run_dir}",
                    "task_cfg.episode_length_s=0.2",
                    *train,
                ],
            ),
            "train",
        )
        ckpt = run_dir / "model_0.pt"
        lengths = []
        for extra in ([], ["task_cfg.episode_length_s=0.1"]):
            out = tmp_path / f"e{len(lengths)}.json"
            overrides = [*base, f"checkpoint={ckpt}", *extra, f"output={out}"]
            cfg = compose(config_name="eval_stage3", overrides=overrides)
            lengths.append(run(cfg, "eval")["episode_length_s"])
        with pytest.raises(ConfigCompositionException, match="task_cfg.nope"):
            compose(config_name="eval_stage3", overrides=[*base, "task_cfg.nope=1"])
    assert lengths == [0.2, 0.1]  # the checkpoint's over the default (10 s), the command line's over both
