"""Both baselines end to end on the CPU through the real command lines: ``train.py stage=baseline method=…
task=navigation num_envs=4 max_iterations=2 device=cpu`` → a weights-only checkpoint of its kind →
``eval.py task=navigation checkpoint=PATH`` (the Stage-III evaluator and report) → ``scripts/tables.py`` renders
the report into its Table-1 cell. Tiny models; the experts and corpus are test_stage2_cli's fixtures."""

from __future__ import annotations

import json

import torch
from cli import run_script as cli
from test_stage2_cli import corpus, experts  # noqa: F401 - module fixtures: synthetic corpus, two tiny experts

from chip.baselines import KINDS
from chip.utils.checkpoint import load_checkpoint

COMMON = ["task=navigation", "num_envs=4", "max_iterations=2", "device=cpu", "save_interval=1"]
TOKENHSI = [
    "env.scenes=[room_000,room_001]",
    "env.pool_points=256",
    "tokenhsi.ppo.num_steps_per_env=4",
    "tokenhsi.ppo.minibatch_size=8",
    "tokenhsi.policy.d_model=16",
    "tokenhsi.policy.n_heads=2",
    "tokenhsi.policy.d_ff=32",
    "tokenhsi.policy.n_layers=1",
    "tokenhsi.policy.tokenizer_hidden=16",
    "tokenhsi.critic.d_model=16",
    "tokenhsi.critic.n_heads=2",
    "tokenhsi.critic.d_ff=32",
    "tokenhsi.critic.head=[16]",
    "tokenhsi.amp.hidden=[16]",
    "tokenhsi.amp.batch_size=8",
]
MASKEDMIMIC = [
    "maskedmimic.num_steps_per_env=4",
    "maskedmimic.minibatch_size=8",
    "maskedmimic.num_learning_epochs=1",
    "maskedmimic.teacher_forcing_iterations=2",
    "maskedmimic.model.d_model=16",
    "maskedmimic.model.n_heads=2",
    "maskedmimic.model.d_ff=32",
    "maskedmimic.model.n_layers=1",
    "maskedmimic.model.tokenizer_hidden=16",
    "maskedmimic.model.latent_dim=4",
    "maskedmimic.model.encoder_hidden=[16]",
    "maskedmimic.model.decoder_hidden=[16]",
]


def moved(a: dict, b: dict) -> list[str]:
    """The floating-point tensors that differ between two state dicts."""
    return [k for k, v in a.items() if torch.is_tensor(v) and v.is_floating_point() and not torch.equal(v, b[k])]


EVAL = ["device=cpu", "num_envs=4", "num_episodes=4", "scenes=[room_000,room_001]"]


def evaluate_and_tabulate(checkpoint, run_id: str, label: str, tmp_path) -> dict:
    """``eval.py task=navigation checkpoint=…`` into ``<results>/<run_id>_s0.json``, then ``tables.py``; returns
    the report after checking the rendered cell."""
    results = tmp_path / "results"
    out = cli(
        "eval.py", "task=navigation", f"checkpoint={checkpoint}", *EVAL, f"output={results / f'{run_id}_s0.json'}"
    )
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads((results / f"{run_id}_s0.json").read_text())
    s = report["summary"]
    assert report["kind"] == "chip.eval.stage3" and report["task"] == "navigation" and s["episodes"] == 4
    assert report["label"].startswith(label) and report["device"] == "cpu" and report["seed"] == 0
    assert 0 <= s["succ_pct"] <= 100 and 0 <= s["fail_pct"] <= 100 and 0 <= s["coll"] <= 1 and s["dist_m"] >= 0
    assert {e["scene"] for e in report["episodes"]} == {"room_000", "room_001"}
    md = tmp_path / "tables.md"
    out = cli("tables.py", f"results_dir={results}", f"output={md}")
    assert out.returncode == 0, out.stderr[-3000:]
    text = md.read_text()
    row = next(line for line in text.splitlines() if line.startswith(f"| {label} |"))
    k = sum(e["success"] for e in report["episodes"])
    from chip.baselines.tables import wilson

    lo, hi = wilson(k, 4)
    assert (
        row.split(" | ")[1] == f"{s['succ_pct']:.1f} ({100 * lo:.1f}–{100 * hi:.1f}) [r{1 if label[0] == 'T' else 4}]"
    )
    assert row.split(" | ")[2] == f"{s['dist_m']:.2f}"
    assert "- result: 4 episodes over seeds [0] on cpu" in text
    assert text.count("not run (no GPU hold yet)") == 20 - 1  # every other run
    return report


def test_tokenhsi_trains_and_the_stage3_evaluator_scores_it(corpus, tmp_path):  # noqa: F811
    run_dir = tmp_path / "run"
    out = cli(
        "train.py", "stage=baseline", "method=tokenhsi", *COMMON, f"corpus={corpus}", f"run_dir={run_dir}", *TOKENHSI
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "disc_accuracy=" in out.stdout and "style_reward=" in out.stdout
    ckpt = load_checkpoint(run_dir / "model_1.pt", KINDS["tokenhsi"])  # weights_only
    assert ckpt["iteration"] == 1 and ckpt["task"] == "navigation" and ckpt["config"]["method"] == "tokenhsi"
    assert ckpt["policy_state_dict"]["log_std"].shape == (29,)
    first = load_checkpoint(run_dir / "model_0.pt", KINDS["tokenhsi"])
    assert any(
        k.startswith("backbone.transformer") for k in moved(ckpt["policy_state_dict"], first["policy_state_dict"])
    )
    assert "log_std" in moved(ckpt["policy_state_dict"], first["policy_state_dict"])
    assert "out.weight" in moved(ckpt["disc_state_dict"], first["disc_state_dict"])  # the discriminator trains
    assert "disc_state_dict" in ckpt and ckpt["context_schema"]["names"] == [
        "height",
        "bps",
        "prox",
        "human_goal",
        "object_goal",
    ]
    assert (run_dir / "config.yaml").is_file() and list(run_dir.glob("events.out.tfevents*"))
    evaluate_and_tabulate(run_dir / "model_1.pt", "tokenhsi_navigation", "TokenHSI-style", tmp_path)


def test_maskedmimic_distils_and_runs_zero_shot(corpus, experts, tmp_path):  # noqa: F811
    run_dir = tmp_path / "run"
    out = cli(
        "train.py",
        "stage=baseline",
        "method=maskedmimic",
        *COMMON,
        f"corpus={corpus}",
        f"experts={experts}",
        f"run_dir={run_dir}",
        *MASKEDMIMIC,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "action_mse=" in out.stdout and "teacher_forcing_beta=0.5" in out.stdout
    ckpt = load_checkpoint(run_dir / "model_1.pt", KINDS["maskedmimic"])
    assert ckpt["teachers"] == ["locomotion", "trashcan"] and ckpt["future_s"] == [0.2, 0.5, 1.0, 2.0]
    assert ckpt["model_config"]["prop_dim"] == ckpt["obs_schema"]["proprio"]["size"]
    changed = moved(
        ckpt["model_state_dict"], load_checkpoint(run_dir / "model_0.pt", KINDS["maskedmimic"])["model_state_dict"]
    )
    for part in ("encoder.", "decoder.", "transformer.", "prior_head.", "time_emb"):
        assert any(k.startswith(part) for k in changed), part  # encoder, prior and decoder all learn
    assert all(
        torch.isfinite(v).all()
        for v in ckpt["model_state_dict"].values()
        if torch.is_tensor(v) and v.is_floating_point()
    )
    evaluate_and_tabulate(run_dir / "model_1.pt", "maskedmimic_navigation", "MaskedMimic-style", tmp_path)


def test_user_errors_are_one_line():
    out = cli("eval.py", "stage=baseline", "task=navigation", full_error=False)
    assert out.returncode == 1 and out.stderr.strip().splitlines() == [
        "error: a baseline checkpoint is evaluated by Stage III's command: python scripts/eval.py task=TASK "
        "checkpoint=PATH"
    ]
    out = cli("train.py", "stage=baseline", "method=amp", "device=cpu", "num_envs=4", full_error=False)
    assert out.returncode == 1 and "field 'method': expected one of ['tokenhsi', 'maskedmimic']" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
