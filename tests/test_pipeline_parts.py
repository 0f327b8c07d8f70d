"""Stage II and III through the runner with stand-in stages: parts in out, unpack, resume, prior, refusals, hold."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from chip.motion.categories import EXPERTS
from chip.pipeline import hold, parts
from chip.pipeline.manifest import Manifest
from chip.pipeline.results import ResultError, unpack_outputs
from chip.pipeline.runner import RunnerConfig, run_pipeline
from chip.utils.checkpoint import load_checkpoint

ROOT = Path(__file__).parents[1]
FAKE_TRAIN = """
import signal, sys, time
from pathlib import Path
import torch
from chip.utils.checkpoint import load_checkpoint, save_checkpoint
args = dict(a.split("=", 1) for a in sys.argv[1:])
stage = int(args["stage"]); kind = f"chip.stage{stage}"
run = Path(args["run_dir"]); run.mkdir(parents=True, exist_ok=True)
print("RESUME", args.get("resume", "none"), flush=True)
if stage == 3:
    prior = load_checkpoint(args["prior_checkpoint"], "chip.stage2")  # the joined Stage-II state, verified
    print("PRIOR", args["prior_checkpoint"], prior["iteration"], prior["prior_state_dict"]["w"].dtype, flush=True)
it = load_checkpoint(args["resume"], kind)["iteration"] + 1 if "resume" in args else 0
torch.manual_seed(it)
net = torch.nn.Linear(8, 8); opt = torch.optim.AdamW(net.parameters())
big = {"w": torch.randn(300_000)}  # 1.2 MB float32: several parts at the tests' part size
def save(i):
    st = {"student_state_dict": net.state_dict(), "prior_state_dict": big, "optimizer_state_dict": opt.state_dict()}
    save_checkpoint(run / f"model_{i}.pt", st, {"stage": stage}, kind, i)
signal.signal(signal.SIGINT, lambda *_: (save(max(it - 1, 0)), sys.exit(130)))
born, last = time.time(), it + 6
while it < last and time.time() - born < 120:
    time.sleep(0.05); it += 1
    if it % 3 == 2: save(it)
save(it); sys.exit(0)
"""
FAKE_EVAL = """
import json, sys
from chip.utils.checkpoint import load_checkpoint
args = dict(a.split("=", 1) for a in sys.argv[1:])
stage = int(args["stage"])
it = load_checkpoint(args["checkpoint"], f"chip.stage{stage}")["iteration"]
if stage == 2:
    a = {"success_rate": 0.8, "mpjpe_m": 0.05}
    t = {"success_rate": 0.9, "mpjpe_m": 0.04}
    rep = {"iteration": it, "tracking": {"student": {"all": a}, "teacher": {"all": t},
           "student_vs_teacher": {"all": {"success_ratio": 0.89, "mpjpe_ratio": 1.25, "meets_goal": False}}}}
else:
    rep = {"task": args["task"], "split": "train", "seed": 0, "protocol": "quick", "device": "cpu",
           "summary": {"episodes": 4, "succ_pct": 50.0, "dist_m": 0.4, "coll": 0.1, "fail_pct": 25.0}}
json.dump(rep, open(args["output"], "w"))
"""


@pytest.fixture()
def repo(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    (repo / "checkpoints").mkdir()
    (repo / "scripts" / "train.py").write_text(textwrap.dedent(FAKE_TRAIN))
    (repo / "scripts" / "eval.py").write_text(textwrap.dedent(FAKE_EVAL))
    m = Manifest()
    for e in EXPERTS:  # every expert at goal: Stage II is next
        rec = m.entry(1, e)
        rec["files"], rec["eval"], rec["at_goal"] = (
            {"policy": f"checkpoints/{e}/policy.pt"},
            {"success_rate": 0.95, "mpjpe_m": 0.05},
            True,
        )
    m.save(repo / "checkpoints" / "MANIFEST.json")
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    monkeypatch.setattr(parts, "PART_BYTES", 300 * 1024)  # a 1.2 MB state: 4+ parts
    return repo


def cfg_for(repo: Path, tmp: Path, tag: str, only: str) -> RunnerConfig:
    return RunnerConfig(
        repo=repo,
        out=tmp / f"out_{tag}",
        work=tmp / f"work_{tag}",
        device="cpu",
        num_envs=2,
        budget_s=300.0,
        eval_reserve_s=20.0,
        min_step_s=1.0,
        save_every_s=0.3,
        only=(only,),
        commit="abc1234",
        device_name="test",
    )


def tree(repo: Path) -> dict[str, bytes]:
    return {str(p.relative_to(repo)): p.read_bytes() for p in sorted((repo / "checkpoints").rglob("*")) if p.is_file()}


def stage2_out(repo: Path, tmp: Path, tag: str = "1") -> RunnerConfig:
    cfg = cfg_for(repo, tmp, tag, "stage2/stage2")
    run_pipeline(cfg)
    return cfg


def test_stage2_runs_unpacks_and_resumes_from_its_parts(repo, tmp_path):
    cfg = stage2_out(repo, tmp_path)
    names = sorted(p.name for p in cfg.out.iterdir())
    part_names = [n for n in names if ".part" in n]
    assert len(part_names) >= 2 and len(names) <= 8 and "stage2_stage2.tar.gz" in names, names
    assert all((cfg.out / n).stat().st_size <= 300 * 1024 for n in part_names)
    rec = json.loads((cfg.out / "MANIFEST.json").read_text())["artefacts"]["stage2/stage2"]
    assert rec["iterations"] == 6 and rec["eval"]["success_ratio"] == 0.89 and rec["at_goal"] is False
    assert rec["state_dropped"] == ["optimizer moments"]
    assert rec["files"]["policy"] == "checkpoints/stage2/stage2_stage2.state.pt.parts.json"
    lines = unpack_outputs(cfg.out, repo, logs_dir=tmp_path / "logs")
    assert any(line.startswith("stage2/stage2: iteration 6") for line in lines), lines
    installed = sorted(p.name for p in (repo / "checkpoints" / "stage2").iterdir())
    assert installed == sorted(["eval.json", "stage2_stage2.state.pt.parts.json", *part_names])
    parts.verify(repo / rec["files"]["policy"])

    cfg2 = stage2_out(repo, tmp_path, "2")  # a fresh host: resumes from the committed parts, joined and verified
    log = (cfg2.work / "train_stage2.log").read_text()
    assert f"RESUME {cfg2.work / 'committed_stage2_stage2.state.pt'}" in log
    rec2 = json.loads((cfg2.out / "MANIFEST.json").read_text())["artefacts"]["stage2/stage2"]
    assert rec2["runs"][-1]["iterations_from"] == 7 and rec2["iterations"] == 13 and len(rec2["runs"]) == 2
    unpack_outputs(cfg2.out, repo, logs_dir=tmp_path / "logs2")
    assert Manifest.load(repo / "checkpoints" / "MANIFEST.json").get(2, "stage2")["iterations"] == 13


def test_bfloat16_when_float32_parts_do_not_fit(repo, tmp_path, monkeypatch):
    from chip.pipeline import runner

    monkeypatch.setattr(runner, "MAX_OUT_FILES", 6)  # MANIFEST, pipeline.log, archive + 3 parts: float32 needs 4
    cfg = stage2_out(repo, tmp_path)
    rec = json.loads((cfg.out / "MANIFEST.json").read_text())["artefacts"]["stage2/stage2"]
    assert any("bfloat16" in d for d in rec["state_dropped"]) and len(list(cfg.out.iterdir())) <= 6
    unpack_outputs(cfg.out, repo, logs_dir=tmp_path / "logs")
    back = runner.materialise(repo / rec["files"]["policy"], tmp_path / "joined.pt", "chip.stage2")
    assert str(load_checkpoint(back, "chip.stage2")["prior_state_dict"]["w"].dtype) == "torch.float32"


def test_stage3_gets_the_joined_stage2_state_as_prior(repo, tmp_path):
    unpack_outputs(stage2_out(repo, tmp_path).out, repo, logs_dir=tmp_path / "logs")
    cfg = cfg_for(repo, tmp_path, "3", "stage3/navigation")
    run_pipeline(cfg)
    log = (cfg.work / "train_navigation.log").read_text()
    assert f"PRIOR {cfg.work / 'stage2_prior.pt'} 6 torch.float32" in log, log
    rec = json.loads((cfg.out / "MANIFEST.json").read_text())["artefacts"]["stage3/navigation"]
    assert rec["eval"]["success_rate"] == 0.5 and rec["eval"]["fail_pct"] == 25.0 and rec["iterations"] == 6
    lines = unpack_outputs(cfg.out, repo, logs_dir=tmp_path / "logs3")
    assert (repo / "checkpoints" / "stage3" / "navigation" / "stage3_navigation.state.pt.parts.json").is_file()
    assert Manifest.load(repo / "checkpoints" / "MANIFEST.json").get(3, "navigation")["iterations"] == 6
    # its evaluation is CHIP's Table-1 cell: written where scripts/tables.py reads it
    from chip.baselines.tables import render

    report = repo / "docs" / "results" / "tables" / "chip_navigation_s0.json"
    assert any(str(report) in line for line in lines) and json.loads(report.read_text())["task"] == "navigation"
    row = next(line for line in render(report.parent).splitlines() if line.startswith("| CHIP |")).split(" | ")
    assert row[1].startswith("50.0 (") and row[5].startswith("not run")  # navigation filled, relocation not run


@pytest.mark.parametrize("damage", ["corrupt", "missing", "truncated"])
def test_a_bad_part_refuses_the_whole_folder(repo, tmp_path, damage):
    cfg = stage2_out(repo, tmp_path)
    before = tree(repo)
    part = sorted(cfg.out.glob("*.part001"))[0]
    if damage == "corrupt":
        data = bytearray(part.read_bytes())
        data[100] ^= 0xFF
        part.write_bytes(bytes(data))
    elif damage == "missing":
        part.unlink()
    else:
        part.write_bytes(part.read_bytes()[:-10])
    with pytest.raises(ResultError) as e:
        unpack_outputs(cfg.out, repo, logs_dir=tmp_path / "logs")
    msg = str(e.value)
    assert (
        "\n" not in msg
        and part.name in msg
        and {"corrupt": "sha256", "missing": "missing", "truncated": "bytes"}[damage] in msg
    ), msg
    assert tree(repo) == before  # nothing applied


def test_index_naming_another_state_is_refused(repo, tmp_path):
    import tarfile

    cfg = stage2_out(repo, tmp_path)
    a = cfg.out / "stage2_stage2.tar.gz"
    with tarfile.open(a) as t:
        members = {m.name: t.extractfile(m).read() for m in t.getmembers()}
    idx = json.loads(members["state.pt.parts.json"])
    idx["name"] = "other.pt"
    members["state.pt.parts.json"] = json.dumps(idx).encode()
    import io

    with tarfile.open(a, "w:gz") as t:
        for n, data in members.items():
            info = tarfile.TarInfo(n)
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))
    before = tree(repo)
    with pytest.raises(ResultError, match="field 'name' is 'other.pt'"):
        unpack_outputs(cfg.out, repo)
    assert tree(repo) == before


def test_hold_collect_brings_parts_as_files_and_names_what_does_not_fit(repo, tmp_path, monkeypatch):
    cfg = stage2_out(repo, tmp_path)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    hold_dir = tmp_path / "hold"
    hold_dir.mkdir()
    (hold_dir / "hold.json").write_text(
        json.dumps({"t0": 0, "deadline": 1e12, "runners": {"stage2": {"pid": dead.pid, "out": str(cfg.out)}}})
    )
    out = tmp_path / "call"
    lines = hold.collect(hold_dir, out, 0.0)
    got = sorted(p.name for p in out.iterdir())
    assert "hold_stage2.tar" in got and sum(".part" in n for n in got) >= 2 and len(got) <= 8, (got, lines)
    applied = hold.unpack_hold(out, repo)
    assert any(line.startswith("stage2/stage2: iteration 6") for line in applied), applied
    assert Manifest.load(repo / "checkpoints" / "MANIFEST.json").get(2, "stage2")["iterations"] == 6

    monkeypatch.setattr(hold, "MAX_FILES", 3)
    out2 = tmp_path / "call2"
    lines = hold.collect(hold_dir, out2, 0.0)
    assert sorted(p.name for p in out2.iterdir()) == ["hold.log"]
    assert any("stage2: not packed" in line and "NAMES=stage2" in line for line in lines), lines
