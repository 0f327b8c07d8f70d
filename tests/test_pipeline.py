"""The GPU pipeline runner (chip/pipeline): planning, manifest, compact states, archives, and run → unpack → resume.

The runner is exercised end to end with stand-in ``scripts/train.py`` / ``scripts/eval.py`` (written below):
they save CHIP checkpoints at a known pace, obey SIGINT like the real stage and print the ``resume=`` they got,
so the runner's own logic (slices, periodic packing, resume choice, manifest, goals) is checked in seconds.
``test_compact_state_resumes_real_stage1`` resumes the real Stage I from a compact state.
"""

from __future__ import annotations

import io
import json
import tarfile
import textwrap
from pathlib import Path

import pytest
import torch

from chip.motion.synthetic import write_synthetic_corpus
from chip.pipeline.manifest import Manifest, ManifestError
from chip.pipeline.plan import expert_order, plan
from chip.pipeline.results import unpack_outputs
from chip.pipeline.runner import RunnerConfig, run_pipeline
from chip.pipeline.state import compact_state, pack, unpack
from chip.utils.checkpoint import load_checkpoint, save_checkpoint
from tests.cli import run_script

KIND = "chip.stage1"
AT_GOAL = {"success_rate": 0.95, "mpjpe_m": 0.05}
BELOW = {"success_rate": 0.50, "mpjpe_m": 0.05}


def manifest_with(**evals) -> Manifest:
    m = Manifest()
    for name, ev in evals.items():
        rec = m.entry(1, name)
        rec["files"], rec["eval"] = {"policy": f"checkpoints/{name}/policy.pt"}, ev
    return m


# ----------------------------------------------------------------------------------------------- planning
def test_expert_order_is_data_weight_order():
    # hand computed from the category table: scene 0.45; each object 0.45/4 = 0.1125; locomotion 0.05 + box 0.05
    assert expert_order() == ["hsi", "trashcan", "plasticbox", "largetable", "woodchair", "locomotion"]


def test_plan_runs_experts_below_goal_then_stage2_then_tasks():
    steps, notes = plan(Manifest())
    assert [s.key for s in steps] == [f"stage1/{e}" for e in expert_order()]
    assert any("stage2/stage2: blocked" in n for n in notes)

    m = manifest_with(hsi=AT_GOAL, trashcan=BELOW)
    steps, _ = plan(m)
    assert steps[0].key == "stage1/trashcan" and "below goal: success 50.0%" in steps[0].why
    assert "stage1/hsi" not in [s.key for s in steps]

    m = manifest_with(**{e: AT_GOAL for e in expert_order()})
    m.artefacts["stage1/woodchair"]["eval"] = {"success_rate": 0.95, "mpjpe_m": 0.09}  # MPJPE over 0.08 m
    assert [s.key for s in plan(m)[0]] == ["stage1/woodchair"]
    m.artefacts["stage1/woodchair"]["gpu_seconds"] = 4000.0  # capped: the pipeline moves on, saying so
    steps, notes = plan(m, max_expert_gpu_s=3600.0)
    assert [s.key for s in steps] == ["stage2/stage2"] and any("woodchair: capped" in n for n in notes)

    m.entry(2, "stage2")["files"] = {"policy": "checkpoints/stage2/model.pt"}
    m.artefacts["stage2/stage2"]["at_goal"] = True
    m.entry(3, "navigation")["eval"] = {"success_rate": 0.95}
    assert [s.key for s in plan(m)[0]] == ["stage3/relocation", "stage3/compositional"]


def test_plan_only_and_skip():
    assert [s.key for s in plan(Manifest(), only=("stage1/plasticbox",))[0]] == ["stage1/plasticbox"]
    keys = [s.key for s in plan(Manifest(), skip=("stage1/hsi", "stage1/locomotion"))[0]]
    assert keys == ["stage1/trashcan", "stage1/plasticbox", "stage1/largetable", "stage1/woodchair"]


# ----------------------------------------------------------------------------------------------- manifest
def test_manifest_round_trip_and_refusals(tmp_path):
    m = manifest_with(hsi=BELOW)
    m.record_run(1, "hsi", {"gpu_seconds": 100.25, "commit": "abc"}, iterations=10)
    m.record_run(1, "hsi", {"gpu_seconds": 50.0}, iterations=20)
    assert m.get(1, "hsi")["gpu_seconds"] == pytest.approx(150.2, abs=0.1) and m.get(1, "hsi")["iterations"] == 20
    path = m.save(tmp_path / "MANIFEST.json")
    assert Manifest.load(path).artefacts == json.loads(json.dumps(m.artefacts))
    assert Manifest.load(tmp_path / "missing.json").artefacts == {}
    path.write_text(json.dumps({"schema_version": 99, "artefacts": {}}))
    with pytest.raises(ManifestError, match="schema_version.*expected 1, got 99"):
        Manifest.load(path)
    path.write_text("{not json")
    with pytest.raises(ManifestError, match="not readable JSON"):
        Manifest.load(path)


# ----------------------------------------------------------------------------------------------- states
def full_checkpoint(path: Path, iteration: int = 7) -> dict:
    """A Stage-I-shaped checkpoint whose AdamW has real moments (one step taken)."""
    net = torch.nn.Linear(300, 200)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-4, weight_decay=1e-6)
    net(torch.randn(4, 300)).square().sum().backward()
    opt.step()
    state = {
        "actor_state_dict": net.state_dict(),
        "critic_state_dict": net.state_dict(),
        "optimizer_state_dict": opt.state_dict(),
        "learning_rate": 3e-4,
    }
    save_checkpoint(path, state, {"expert": "hsi"}, KIND, iteration)
    return state


def test_compact_state_drops_only_the_optimizer_moments(tmp_path):
    state = full_checkpoint(tmp_path / "model_7.pt")
    out = compact_state(tmp_path / "model_7.pt", tmp_path / "state.pt", KIND)
    c = load_checkpoint(out, KIND)
    assert c["iteration"] == 7 and c["config"] == {"expert": "hsi"} and c["compact"] is True
    for k, v in state["actor_state_dict"].items():
        assert torch.equal(c["actor_state_dict"][k], v)
    assert c["optimizer_state_dict"]["state"] == {}
    assert c["optimizer_state_dict"]["param_groups"][0]["lr"] == 3e-4
    # the weights dominate: moments (2 x 60 k floats) gone -> about a third of the full file
    assert out.stat().st_size < 0.45 * (tmp_path / "model_7.pt").stat().st_size
    fresh = torch.optim.AdamW(torch.nn.Linear(300, 200).parameters(), lr=1.0)
    fresh.load_state_dict(c["optimizer_state_dict"])  # loads into a new optimiser unchanged
    assert fresh.param_groups[0]["lr"] == 3e-4


def test_pack_unpack_round_trip_and_refuses_unsafe_members(tmp_path):
    (tmp_path / "a.bin").write_bytes(b"\x00\x01" * 1000)
    (tmp_path / "b.json").write_text('{"x": 1}')
    archive = pack(
        tmp_path / "out" / "stage1_hsi.tar.gz",
        {"policy.pt": tmp_path / "a.bin", "eval.json": tmp_path / "b.json", "missing.pt": tmp_path / "nope"},
    )
    got = unpack(archive, tmp_path / "back")
    assert sorted(got) == ["eval.json", "policy.pt"]
    assert (tmp_path / "back" / "policy.pt").read_bytes() == b"\x00\x01" * 1000
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        info = tarfile.TarInfo("../escape.txt")
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    (tmp_path / "evil.tar.gz").write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="not a flat regular file"):
        unpack(tmp_path / "evil.tar.gz", tmp_path / "back2")
    assert not (tmp_path / "escape.txt").exists()


# ----------------------------------------------------------------------------------------------- runner
FAKE_TRAIN = """
import os, signal, sys, time
from pathlib import Path
import torch
from chip.utils.checkpoint import load_checkpoint, save_checkpoint
args = dict(a.split("=", 1) for a in sys.argv[1:])
run = Path(args["run_dir"]); run.mkdir(parents=True, exist_ok=True)
print("RESUME", args.get("resume", "none"), flush=True)
it = load_checkpoint(args["resume"], "chip.stage1")["iteration"] + 1 if "resume" in args else 0
net = torch.nn.Linear(8, 8); opt = torch.optim.AdamW(net.parameters())
def save(i):
    st = {"actor_state_dict": net.state_dict(), "critic_state_dict": net.state_dict(),
          "optimizer_state_dict": opt.state_dict()}
    save_checkpoint(run / f"model_{i}.pt", st, {"expert": args["expert"]}, "chip.stage1", i)
    save_checkpoint(run / "policy.pt", {"actor_state_dict": net.state_dict(), "policy_only": True},
                    {"expert": args["expert"]}, "chip.stage1", i)
def on_int(*_):
    save(max(it - 1, 0)); sys.exit(130)
signal.signal(signal.SIGINT, on_int)
born, last = time.time(), it + int(os.environ.get("FAKE_ITERS", "10"))
while it < last and time.time() - born < 120:  # ends by itself (also when orphaned by a killed runner)
    time.sleep(0.05); it += 1
    if it % 5 == 4: save(it)
save(it); sys.exit(0)
"""
FAKE_EVAL = """
import json, os, sys
from chip.utils.checkpoint import load_checkpoint
args = dict(a.split("=", 1) for a in sys.argv[1:])
it = load_checkpoint(args["checkpoint"], "chip.stage1")["iteration"]
success = float(os.environ.get("FAKE_SUCCESS", "0.5"))
json.dump({"success_rate": success, "mean_body_pos_error_m": 0.05, "num_clips": 3, "iteration": it,
           "fall_rate": 0.0}, open(args["output"], "w"))
"""


@pytest.fixture()
def fake_repo(tmp_path):
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    (repo / "checkpoints").mkdir()
    (repo / "scripts" / "train.py").write_text(textwrap.dedent(FAKE_TRAIN))
    (repo / "scripts" / "eval.py").write_text(textwrap.dedent(FAKE_EVAL))
    return repo


def runner_cfg(repo: Path, tmp: Path, name: str, budget_s: float, **kw) -> RunnerConfig:
    return RunnerConfig(
        repo=repo,
        out=tmp / f"out_{name}",
        work=tmp / f"work_{name}",
        device="cpu",
        num_envs=2,
        budget_s=budget_s,
        eval_reserve_s=20.0,
        min_step_s=1.0,
        save_every_s=0.5,
        only=("stage1/hsi",),
        commit="abc1234",
        device_name="test",
        **kw,
    )


def test_run_unpack_resume_until_goal(fake_repo, tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parents[1]))
    # run 1 (a fresh host): trains from scratch, below goal
    cfg = runner_cfg(fake_repo, tmp_path, "1", budget_s=300.0)  # the stand-in ends after 10 iterations
    run_pipeline(cfg)
    names = sorted(p.name for p in cfg.out.iterdir())
    assert names == ["MANIFEST.json", "pipeline.log", "stage1_hsi.tar.gz"]
    rec = json.loads((cfg.out / "MANIFEST.json").read_text())["artefacts"]["stage1/hsi"]
    assert rec["iterations"] == 10 and rec["runs"][-1]["iterations_from"] == 0 and not rec["runs"][-1]["partial"]
    assert rec["eval"]["success_rate"] == 0.5 and rec["at_goal"] is False
    assert rec["runs"][-1]["commit"] == "abc1234" and rec["runs"][-1]["command"].startswith("python scripts/train.py")
    assert "RESUME none" in (cfg.work / "train_hsi.log").read_text()
    unpack_outputs(cfg.out, fake_repo, logs_dir=tmp_path / "logs")
    state = load_checkpoint(fake_repo / "checkpoints" / "hsi" / "state.pt", KIND)
    assert state["iteration"] == rec["iterations"] and state["optimizer_state_dict"]["state"] == {}
    assert (fake_repo / "checkpoints" / "hsi" / "eval.json").is_file()

    # run 2 (another fresh host): resumes from the committed compact state and reaches the goal
    monkeypatch.setenv("FAKE_SUCCESS", "0.95")
    cfg2 = runner_cfg(fake_repo, tmp_path, "2", budget_s=300.0)
    run_pipeline(cfg2)
    assert f"RESUME {fake_repo / 'checkpoints' / 'hsi' / 'state.pt'}" in (cfg2.work / "train_hsi.log").read_text()
    rec2 = json.loads((cfg2.out / "MANIFEST.json").read_text())["artefacts"]["stage1/hsi"]
    assert rec2["runs"][-1]["iterations_from"] == rec["iterations"] + 1 and len(rec2["runs"]) == 2
    assert rec2["gpu_seconds"] == pytest.approx(sum(r["gpu_seconds"] for r in rec2["runs"]), abs=0.2)
    assert rec2["at_goal"] is True and "state" not in rec2["files"]
    unpack_outputs(cfg2.out, fake_repo, logs_dir=tmp_path / "logs2")
    assert not (fake_repo / "checkpoints" / "hsi" / "state.pt").exists()  # finished: no state in the tree
    local = Manifest.load(fake_repo / "checkpoints" / "MANIFEST.json")
    assert local.get(1, "hsi")["at_goal"] and "stage1/hsi" not in [s.key for s in plan(local)[0]]


def test_killed_run_keeps_its_last_packed_state(fake_repo, tmp_path, monkeypatch):
    """The command limit kills the runner mid-step: out still holds a state and a partial manifest record."""
    import os
    import signal
    import subprocess
    import sys
    import time

    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parents[1]))
    monkeypatch.setenv("FAKE_ITERS", "100000")
    cfg = runner_cfg(fake_repo, tmp_path, "k", budget_s=600.0)
    code = (
        f"from pathlib import Path; from chip.pipeline.runner import RunnerConfig, run_pipeline; "
        f"run_pipeline(RunnerConfig(repo=Path({str(fake_repo)!r}), out=Path({str(cfg.out)!r}), "
        f"work=Path({str(cfg.work)!r}), device='cpu', budget_s=600, save_every_s=0.5, min_step_s=1, "
        f"only=('stage1/hsi',)))"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=fake_repo, start_new_session=True)
    manifest = cfg.out / "MANIFEST.json"
    try:  # kill the runner once it has packed a partial state (at most 120 s on a loaded machine)
        for _ in range(1200):
            if manifest.is_file() and "stage1/hsi" in manifest.read_text():
                break
            time.sleep(0.1)
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:  # the stand-in trainer runs in its own session: end it too
        subprocess.run(["pkill", "-f", f"run_dir={cfg.work}"], check=False)
    rec = json.loads((cfg.out / "MANIFEST.json").read_text())["artefacts"]["stage1/hsi"]
    assert rec["runs"][-1]["partial"] is True and rec["iterations"] >= 4
    got = unpack(cfg.out / "stage1_hsi.tar.gz", tmp_path / "k_back")
    # the archive's own record names exactly its state; the manifest may be one snapshot older (a kill between the
    # archive's write and the manifest's), never newer
    own = json.loads(got["record.json"].read_text())
    assert load_checkpoint(got["state.pt"], KIND)["iteration"] == own["iterations"] >= rec["iterations"]
    assert own["runs"][-1]["partial"] is True
    # the kill between the two writes, made certain: a manifest one snapshot older than the archive
    doc = json.loads((cfg.out / "MANIFEST.json").read_text())
    doc["artefacts"]["stage1/hsi"] = {**own, "iterations": own["iterations"] - 5}
    (cfg.out / "MANIFEST.json").write_text(json.dumps(doc))
    unpack_outputs(cfg.out, fake_repo, logs_dir=tmp_path / "k_logs")
    local = Manifest.load(fake_repo / "checkpoints" / "MANIFEST.json").get(1, "hsi")
    state = load_checkpoint(fake_repo / "checkpoints" / "hsi" / "state.pt", KIND)
    assert local["iterations"] == state["iteration"] == own["iterations"]  # the archive's record won


def test_compact_state_resumes_real_stage1(tmp_path):
    corpus = write_synthetic_corpus(tmp_path / "corpus", ("trashcan",), 2, 2.0)
    run = tmp_path / "run"
    common = ("stage=1", "expert=trashcan", "num_envs=4", "device=cpu", f"corpus={corpus}")
    out = run_script("train.py", *common, "max_iterations=2", f"run_dir={run}")
    assert out.returncode == 0, out.stderr[-2000:]
    state = compact_state(run / "model_1.pt", tmp_path / "state.pt", KIND)
    out = run_script("train.py", *common, "max_iterations=1", f"run_dir={tmp_path / 'run2'}", f"resume={state}")
    assert out.returncode == 0, out.stderr[-2000:]
    resumed = load_checkpoint(tmp_path / "run2" / "model_2.pt", KIND)
    assert resumed["iteration"] == 2  # the counter continued from the compact state
    full = load_checkpoint(run / "model_1.pt", KIND)
    step = lambda c: max(int(s["step"]) for s in c["optimizer_state_dict"]["state"].values())  # noqa: E731
    assert 2 * step(resumed) == step(full)  # fresh moments: one iteration's updates after two iterations' worth
    norm = "obs_normalizer.count"  # the observation normaliser carried over (not restarted)
    assert int(resumed["actor_state_dict"][norm]) > int(full["actor_state_dict"][norm])


def test_a_committed_policy_without_state_is_not_replaced_by_a_fresh_run(fake_repo, tmp_path, monkeypatch):
    """trashcan's committed policy (87 %) has no resumable state: a run from scratch would overwrite it."""
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parents[1]))
    manifest_with(hsi=BELOW).save(fake_repo / "checkpoints" / "MANIFEST.json")
    cfg = runner_cfg(fake_repo, tmp_path, "r", budget_s=300.0)
    run_pipeline(cfg)
    assert not (cfg.out / "stage1_hsi.tar.gz").exists() and not (cfg.work / "train_hsi.log").exists()
    assert "no resumable state" in (cfg.out / "pipeline.log").read_text()
    cfg = runner_cfg(fake_repo, tmp_path, "r2", budget_s=300.0, restart=("stage1/hsi",))
    run_pipeline(cfg)
    assert (cfg.out / "stage1_hsi.tar.gz").is_file()  # allowed explicitly: starts over
