"""The baselines as runner steps (issue 31 §5): plan order, blocking and budget parity; a baseline step through the
runner with stand-in stages to a manifest record, an unpack and a Table-1 cell; the unpack's refusals; a hold.

The stand-in ``scripts/train.py`` saves a baseline checkpoint of its method's kind every few iterations until
SIGINT (then its last iteration), so the runner's time keeping is what ends it; the stand-in ``scripts/eval.py``
writes a Stage-III report (2 of 4 episodes successful) for the task it is given.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tarfile
import textwrap
from pathlib import Path

import pytest
from test_stage2_cli import corpus  # noqa: F401 - module fixture: a synthetic corpus

from chip.baselines import KINDS
from chip.baselines.tables import render
from chip.motion.categories import EXPERTS
from chip.pipeline import parts
from chip.pipeline.manifest import Manifest
from chip.pipeline.plan import BUDGET_SLACK_S, STAGE3_TASKS, chip_budget_s, plan
from chip.pipeline.results import ResultError, unpack_outputs
from chip.pipeline.runner import RunnerConfig, run_pipeline
from chip.utils.checkpoint import load_checkpoint, save_checkpoint

ROOT = Path(__file__).parents[1]
FAKE_TRAIN = """
import os, signal, sys, time
stop = []
signal.signal(signal.SIGINT, lambda *_: stop.append(1))  # before the imports: a SIGINT is never lost
from pathlib import Path
import torch
from chip.utils.checkpoint import save_checkpoint
args = dict(a.split("=", 1) for a in sys.argv[1:])
print("ARGS", " ".join(sys.argv[1:]), flush=True)
assert args["stage"] == "baseline" and "resume" not in args
method = args["method"]; kind = f"chip.baseline.{method}"
run = Path(args["run_dir"]); run.mkdir(parents=True, exist_ok=True)
net = torch.nn.Linear(8, 8); opt = torch.optim.AdamW(net.parameters())
net(torch.randn(2, 8)).sum().backward(); opt.step()
def save(i):
    st = {"policy_state_dict": net.state_dict(), "optimizer_state_dict": opt.state_dict(), "method": method,
          "task": args.get("task", "navigation")}
    if method == "tokenhsi":
        st.update(disc_state_dict=net.state_dict(), disc_optimizer_state_dict=opt.state_dict())
    save_checkpoint(run / f"model_{i}.pt", st, {"method": method}, kind, i)
it, born = 0, time.time()
while not stop and time.time() - born < 120:
    time.sleep(0.05); it += 1
    if it % 4 == 3: save(it)
save(it); sys.exit(130 if stop else 0)
"""
FAKE_EVAL = """
import json, sys
from chip.baselines import KINDS, baseline_method
from chip.utils.checkpoint import load_checkpoint
args = dict(a.split("=", 1) for a in sys.argv[1:])
method = baseline_method(args["checkpoint"])
it = load_checkpoint(args["checkpoint"], KINDS[method])["iteration"]
rows = [{"scene": "room_000", "success": i < 2} for i in range(4)]
json.dump({"kind": "chip.eval.stage3", "task": args["task"], "split": "train", "protocol": "quick", "method": method,
           "seed": 0, "device": "cpu", "iteration": it, "episodes": rows,
           "summary": {"episodes": 4, "succ_pct": 50.0, "dist_m": 0.4, "coll": 0.1, "fail_pct": 25.0}},
          open(args["output"], "w"))
"""


def chip_run(train_s: float, partial: bool = False, **extra) -> dict:
    return {"gpu_seconds": train_s + 30.0, "train_seconds": train_s, "partial": partial, **extra}


def chip_manifest(stage2_s: float | None = 8.0, stage3_s: dict[str, float] | None = None) -> Manifest:
    """Every expert at goal; Stage II (``stage2_s`` training seconds) and the tasks of ``stage3_s`` trained, at goal."""
    m = Manifest()
    for e in EXPERTS:
        rec = m.entry(1, e)
        rec["files"], rec["eval"], rec["at_goal"] = (
            {"policy": f"checkpoints/{e}/policy.pt"},
            {"success_rate": 0.95, "mpjpe_m": 0.05},
            True,
        )
    if stage2_s is not None:
        rec = m.entry(2, "stage2")
        rec.update(files={"policy": "checkpoints/stage2/stage2_stage2.state.pt.parts.json"}, at_goal=True)
        m.record_run(2, "stage2", chip_run(stage2_s))
    for task, s in (stage3_s or {}).items():
        rec = m.entry(3, task)
        rec["eval"], rec["at_goal"] = {"success_rate": 0.95}, True
        m.record_run(3, task, chip_run(s))
    return m


# ----------------------------------------------------------------------------------------------- plan
def test_baselines_come_after_the_tasks_blocked_until_chip_ran_with_chip_s_training_seconds():
    steps, notes = plan(chip_manifest(stage2_s=None))
    assert not [s for s in steps if s.stage == "baseline"]
    assert sum("blocked until CHIP's" in n for n in notes) == 4, notes  # every baseline waits for its CHIP run

    m = chip_manifest(stage2_s=300.0)
    m.record_run(3, "navigation", chip_run(120.0))
    m.record_run(3, "navigation", {"gpu_seconds": 50.0})  # an older run without train_seconds: its GPU-seconds
    m.record_run(3, "navigation", chip_run(999.0, partial=True))  # a partial run is not (yet) CHIP's training
    steps, notes = plan(m)
    keys = [s.key for s in steps]
    assert keys == [
        "stage3/navigation",
        "stage3/relocation",
        "stage3/compositional",
        "baseline/tokenhsi-navigation",
        "baseline/maskedmimic",
    ], keys  # after every Stage-III task; one MaskedMimic
    budget = {s.key: s.budget_s for s in steps}
    assert budget["baseline/tokenhsi-navigation"] == 170.0 and budget["baseline/maskedmimic"] == 300.0
    assert any(n.startswith("baseline/tokenhsi-relocation: blocked") for n in notes)
    assert any(n.startswith("baseline/tokenhsi-compositional: blocked") for n in notes)

    def planned(runs: list[dict]) -> list[str]:
        b = m.entry("baseline", "tokenhsi-navigation")
        b["runs"] = runs
        return [s.key for s in plan(m)[0] if s.key == "baseline/tokenhsi-navigation"]

    assert planned([chip_run(170.0 - BUDGET_SLACK_S / 2)]) == []  # spent: not planned again
    assert planned([chip_run(100.0)]) != []  # a short run starts over
    assert planned([chip_run(100.0), chip_run(100.0)]) != []  # two short runs are not one of 200 s (no resume)
    assert planned([chip_run(170.0), chip_run(200.0, partial=True)]) != []  # a new run was cut off
    assert planned([chip_run(170.0)]) == []
    m.record_run(3, "navigation", chip_run(100.0))  # CHIP trained on: the baseline's budget grows with it
    assert planned([chip_run(170.0)]) != [] and chip_budget_s(m.get(3, "navigation")) == 270.0
    assert [s.key for s in plan(m, only=("baseline",))[0]] == ["baseline/tokenhsi-navigation", "baseline/maskedmimic"]


# ----------------------------------------------------------------------------------------------- runner
@pytest.fixture()
def repo(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    (repo / "checkpoints").mkdir()
    (repo / "scripts" / "train.py").write_text(textwrap.dedent(FAKE_TRAIN))
    (repo / "scripts" / "eval.py").write_text(textwrap.dedent(FAKE_EVAL))
    chip_manifest(stage2_s=6.0, stage3_s={"navigation": 8.0}).save(repo / "checkpoints" / "MANIFEST.json")
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    return repo


def cfg_for(repo: Path, tmp: Path, tag: str, only: tuple[str, ...], budget_s: float = 300.0) -> RunnerConfig:
    return RunnerConfig(
        repo=repo,
        out=tmp / f"out_{tag}",
        work=tmp / f"work_{tag}",
        device="cpu",
        num_envs=2,
        budget_s=budget_s,
        eval_reserve_s=30.0,
        min_step_s=1.0,
        save_every_s=0.5,
        only=only,
        commit="abc1234",
        device_name="test",
    )


def cell(text: str, label: str, col: int) -> str:
    return next(line for line in text.splitlines() if line.startswith(f"| {label} |")).split(" | ")[col]


def test_baselines_train_chip_s_seconds_land_in_the_manifest_and_fill_table_1(repo, tmp_path):
    cfg = cfg_for(repo, tmp_path, "1", ("baseline/tokenhsi-navigation", "baseline/maskedmimic"))
    run_pipeline(cfg)
    names = sorted(p.name for p in cfg.out.iterdir())
    assert {"baseline_tokenhsi-navigation.tar.gz", "baseline_maskedmimic.tar.gz"} <= set(names) and len(names) <= 8
    log = (cfg.work / "train_tokenhsi-navigation.log").read_text()
    assert "ARGS stage=baseline method=tokenhsi" in log and "task=navigation" in log and "resume=" not in log
    log = (cfg.work / "train_maskedmimic.log").read_text()
    assert f"experts={repo / 'checkpoints'}" in log and "method=maskedmimic" in log
    arts = json.loads((cfg.out / "MANIFEST.json").read_text())["artefacts"]
    for key, budget, tasks in (
        ("baseline/tokenhsi-navigation", 8.0, ["navigation"]),
        ("baseline/maskedmimic", 6.0, list(STAGE3_TASKS)),
    ):
        rec = arts[key]
        run = rec["runs"][-1]
        # budget parity: trained CHIP's training seconds (not the invocation's 300 s), stopped by the runner
        assert rec["budget"]["train_seconds"] == budget and not run["partial"], rec
        assert budget <= run["train_seconds"] < budget + BUDGET_SLACK_S, run
        assert rec["at_goal"] is True and sorted(rec["eval"]) == sorted(tasks), rec
        assert all(rec["eval"][t]["success_rate"] == 0.5 for t in tasks)
        assert "optimizer moments" in rec["state_dropped"][0]

    lines = unpack_outputs(cfg.out, repo, logs_dir=tmp_path / "logs", tables_dir=tmp_path / "tables")
    assert any(line.startswith("baseline/maskedmimic: iteration") and "budget 6 s (spent)" in line for line in lines)
    base = repo / "checkpoints" / "baseline"
    idx = base / "tokenhsi-navigation" / "baseline_tokenhsi-navigation.state.pt.parts.json"
    joined = parts.join(idx, tmp_path / "joined.pt")
    ckpt = load_checkpoint(joined, KINDS["tokenhsi"])
    assert ckpt["optimizer_state_dict"]["state"] == {} and ckpt["disc_optimizer_state_dict"]["state"] == {}
    assert sorted(p.name for p in (base / "maskedmimic").glob("eval_*.json")) == [
        f"eval_{t}.json" for t in sorted(STAGE3_TASKS)
    ]
    committed = Manifest.load(repo / "checkpoints" / "MANIFEST.json")
    assert committed.get("baseline", "maskedmimic")["eval"]["relocation"]["success_rate"] == 0.5
    assert not [
        s
        for s in plan(committed)[0]
        if s.stage == "baseline" and s.name != "tokenhsi-relocation" and s.name != "tokenhsi-compositional"
    ]  # spent: not planned again

    reports = sorted(p.name for p in (tmp_path / "tables").iterdir())
    assert reports == sorted(["tokenhsi_navigation_s0.json", *(f"maskedmimic_{t}_s0.json" for t in STAGE3_TASKS)])
    text = render(tmp_path / "tables")
    assert cell(text, "TokenHSI-style", 1).startswith("50.0 (") and cell(text, "TokenHSI-style", 2) == "0.40"
    assert cell(text, "TokenHSI-style", 5).startswith("not run")  # relocation: its CHIP run does not exist yet
    assert cell(text, "MaskedMimic-style", 1).startswith("50.0 (") and cell(text, "MaskedMimic-style", 5).startswith(
        "50.0 ("
    )


def test_a_baseline_is_not_started_without_its_whole_budget(repo, tmp_path):
    m = Manifest.load(repo / "checkpoints" / "MANIFEST.json")
    m.record_run(3, "navigation", chip_run(500.0))  # 508 s: more than this invocation has
    m.save(repo / "checkpoints" / "MANIFEST.json")
    cfg = cfg_for(repo, tmp_path, "n", ("baseline/tokenhsi-navigation",), budget_s=200.0)
    run_pipeline(cfg)
    assert not (cfg.out / "baseline_tokenhsi-navigation.tar.gz").exists()
    assert not (cfg.work / "train_tokenhsi-navigation.log").exists()
    log = (cfg.out / "pipeline.log").read_text()
    assert "must train 508 s in one run" in log and "no resume" in log, log


# ----------------------------------------------------------------------------------------------- unpack
def rewrite(archive: Path, changes: dict[str, bytes]) -> None:
    with tarfile.open(archive) as t:
        members = {m.name: t.extractfile(m).read() for m in t.getmembers()}
    members.update(changes)
    with tarfile.open(archive, "w:gz") as t:
        for n, data in members.items():
            info = tarfile.TarInfo(n)
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))


def tree(repo: Path) -> dict[str, bytes]:
    return {str(p.relative_to(repo)): p.read_bytes() for p in sorted((repo / "checkpoints").rglob("*")) if p.is_file()}


@pytest.fixture()
def baseline_out(repo, tmp_path):
    cfg = cfg_for(repo, tmp_path, "u", ("baseline/tokenhsi-navigation",))
    run_pipeline(cfg)
    return cfg.out


def test_unpack_refuses_a_report_of_another_task(repo, baseline_out, tmp_path):
    a = baseline_out / "baseline_tokenhsi-navigation.tar.gz"
    with tarfile.open(a) as t:
        rep = json.loads(t.extractfile("eval_navigation.json").read())
    rewrite(a, {"eval_navigation.json": json.dumps({**rep, "task": "relocation"}).encode()})
    before = tree(repo)
    with pytest.raises(ResultError, match="member eval_navigation.json: field 'task': expected 'navigation'"):
        unpack_outputs(baseline_out, repo, tables_dir=tmp_path / "tables")
    assert tree(repo) == before and not (tmp_path / "tables").exists()


def test_unpack_loads_the_joined_weights_as_the_baseline_s_kind(repo, baseline_out, tmp_path):
    """Parts holding a MaskedMimic-style checkpoint in the TokenHSI-style archive: refused, nothing applied."""
    a = baseline_out / "baseline_tokenhsi-navigation.tar.gz"
    rec = json.loads((baseline_out / "MANIFEST.json").read_text())["artefacts"]["baseline/tokenhsi-navigation"]
    stem = "baseline_tokenhsi-navigation.state.pt"
    other = save_checkpoint(tmp_path / stem, {"model_state_dict": {}}, {}, KINDS["maskedmimic"], rec["iterations"])
    for p in baseline_out.glob(f"{stem}.part*"):
        p.unlink()
    index = parts.split(other, baseline_out)
    rewrite(a, {"state.pt.parts.json": index.read_bytes()})
    index.unlink()
    before = tree(repo)
    with pytest.raises(ResultError, match="joined parts.*kind"):
        unpack_outputs(baseline_out, repo, tables_dir=tmp_path / "tables")
    assert tree(repo) == before


def test_unpack_refuses_an_unknown_baseline_archive(repo, baseline_out, tmp_path):
    os.rename(baseline_out / "baseline_tokenhsi-navigation.tar.gz", baseline_out / "baseline_tokenhsi-dance.tar.gz")
    with pytest.raises(ResultError, match="baseline_<name>.tar.gz with <name> one of"):
        unpack_outputs(baseline_out, repo)


# ----------------------------------------------------------------------------------------------- hold
def test_hold_start_with_steps_naming_a_baseline(repo, tmp_path):
    (repo / "scripts" / "gpu").symlink_to(ROOT / "scripts" / "gpu")
    hold_dir = tmp_path / "hold"
    env = dict(
        os.environ,
        PYTHONPATH=str(ROOT),
        HOLD_DIR=str(hold_dir),
        DEVICE="cpu",
        NUM_ENVS="2",
        SAVE_EVERY_S="0.5",
        EVAL_RESERVE_S="30",
        MIN_STEP_S="1",
        HOLD_S="200",
        END_MARGIN_S="5",
        CHIP_COMMIT="abc1234",
    )
    hold_py = [sys.executable, str(repo / "scripts" / "gpu" / "hold.py")]
    bad = subprocess.run([*hold_py, "start"], env={**env, "STEPS": "baseline/dance"}, capture_output=True, text=True)
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "'baseline/dance' is not a step" in bad.stderr
    r = subprocess.run(
        [*hold_py, "start"], env={**env, "STEPS": "baseline/tokenhsi-navigation"}, capture_output=True, text=True
    )
    assert r.returncode == 0 and "tokenhsi-navigation runner pid" in r.stdout, r.stderr
    pid = json.loads((hold_dir / "hold.json").read_text())["runners"]["tokenhsi-navigation"]["pid"]
    try:
        out = tmp_path / "call"
        c = subprocess.run([*hold_py, "collect", "120"], env={**env, "OUT": str(out)}, capture_output=True, text=True)
        assert c.returncode == 0 and "tokenhsi-navigation: finished" in c.stdout, c.stdout + c.stderr
    finally:
        try:
            os.killpg(pid, 9)
        except ProcessLookupError:
            pass
    got = sorted(p.name for p in out.iterdir())
    assert "hold_tokenhsi-navigation.tar" in got and any(
        n.startswith("baseline_tokenhsi-navigation.state.pt.part") for n in got
    ), got
    u = subprocess.run([*hold_py, "unpack", str(out)], env=env, capture_output=True, text=True)
    assert u.returncode == 0 and "baseline/tokenhsi-navigation: iteration" in u.stdout, u.stdout + u.stderr
    rec = Manifest.load(repo / "checkpoints" / "MANIFEST.json").get("baseline", "tokenhsi-navigation")
    assert rec["at_goal"] and 8.0 <= rec["runs"][-1]["train_seconds"] < 8.0 + BUDGET_SLACK_S
    assert (repo / "docs" / "results" / "tables" / "tokenhsi_navigation_s0.json").is_file()


# ----------------------------------------------------------------------------------------------- the real baseline
def test_the_real_tiny_tokenhsi_through_the_runner(corpus, tmp_path, monkeypatch):  # noqa: F811
    """``train.py stage=baseline method=tokenhsi`` (tiny, 4 CPU envs) for CHIP's 40 s, stopped by the runner's
    SIGINT, evaluated by the real ``eval.py task=navigation``, unpacked into a Table-1 cell."""
    from test_baselines_cli import TOKENHSI

    repo = tmp_path / "repo"
    (repo / "checkpoints").mkdir(parents=True)
    (repo / "scripts").symlink_to(ROOT / "scripts")
    chip_manifest(stage3_s={"navigation": 40.0}).save(repo / "checkpoints" / "MANIFEST.json")
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    cfg = RunnerConfig(
        repo=repo,
        out=tmp_path / "out",
        work=tmp_path / "work",
        corpus=str(corpus),
        device="cpu",
        num_envs=4,
        budget_s=600.0,
        eval_reserve_s=240.0,
        min_step_s=1.0,
        save_every_s=10.0,
        only=("baseline/tokenhsi-navigation",),
        train_args=tuple(TOKENHSI),
        eval_args=("num_envs=4", "num_episodes=4", "scenes=[room_000,room_001]"),
    )
    run_pipeline(cfg)
    log = (cfg.work / "train_tokenhsi-navigation.log").read_text()
    rec = json.loads((cfg.out / "MANIFEST.json").read_text())["artefacts"].get("baseline/tokenhsi-navigation")
    assert rec is not None and rec["at_goal"], log[-3000:]
    assert "interrupted after iteration" in log  # the runner's SIGINT ended it, not max_iterations
    assert 40.0 <= rec["runs"][-1]["train_seconds"] < 40.0 + BUDGET_SLACK_S
    assert rec["eval"]["navigation"]["episodes"] == 4
    unpack_outputs(cfg.out, repo, logs_dir=tmp_path / "logs", tables_dir=tmp_path / "tables")
    report = json.loads((tmp_path / "tables" / "tokenhsi_navigation_s0.json").read_text())
    assert report["method"] == "tokenhsi" and report["trained_task"] == "navigation"
    assert cell(render(tmp_path / "tables"), "TokenHSI-style", 1).startswith(f"{report['summary']['succ_pct']:.1f} (")
