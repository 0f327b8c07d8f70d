"""Results from another machine (chip/pipeline/results.py): validated whole, then applied all or nothing.

Each test builds a valid results folder (what a pipeline runner's ``$OUT`` holds: ``MANIFEST.json`` and one
``stage1_<expert>.tar.gz`` with ``record.json``), breaks one thing, and checks the refusal is one line naming the
archive and the field, and that ``checkpoints/`` is byte-identical to before.
"""

from __future__ import annotations

import gzip
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
import torch

from chip.pipeline import results
from chip.pipeline.hold import unpack_hold
from chip.pipeline.manifest import Manifest
from chip.pipeline.results import ResultError, apply_results, recover, unpack_outputs
from chip.pipeline.state import pack
from chip.utils.checkpoint import WriteFailed, load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[1]
KIND = "chip.stage1"


def run(i: int, to: int, partial: bool = False) -> dict:
    return {
        "commit": f"c{i}",
        "device": "test",
        "started": f"2026-12-0{i}",
        "gpu_seconds": 10.0,
        "iterations_from": 0,
        "iterations_to": to,
        "partial": partial,
    }


def make_record(name: str, iterations: int, runs: list[dict], at_goal: bool = False) -> dict:
    base = f"checkpoints/{name}"
    return {
        "stage": 1,
        "name": name,
        "iterations": iterations,
        "gpu_seconds": 10.0 * len(runs),
        "at_goal": at_goal,
        "eval": {"success_rate": 0.5, "mpjpe_m": 0.05, "num_clips": 3},
        "files": {"policy": f"{base}/policy.pt", "state": f"{base}/state.pt", "eval": f"{base}/eval.json"},
        "runs": runs,
    }


def build(out: Path, name: str = "hsi", iterations: int = 10, runs: list[dict] | None = None, **edit) -> Path:
    """Add a valid ``stage1_<name>.tar.gz`` (and its manifest record) to ``out``. ``edit``: ``record`` (a dict
    merged into the record), ``state_it`` (the state's iteration), ``policy_bytes`` / ``eval_bytes`` (raw bytes as
    policy.pt / eval.json), ``train_log`` (its text)."""
    work = out.parent / f"work_{out.name}_{name}"
    work.mkdir(parents=True, exist_ok=True)
    rec = make_record(name, iterations, runs if runs is not None else [run(1, iterations)]) | edit.get("record", {})
    w = torch.full((4,), float(iterations))
    if "policy_bytes" in edit:
        (work / "policy.pt").write_bytes(edit["policy_bytes"])
    else:
        save_checkpoint(work / "policy.pt", {"actor_state_dict": {"w": w}}, {"expert": name}, KIND, iterations)
    save_checkpoint(
        work / "state.pt",
        {"actor_state_dict": {"w": w}, "compact": True},
        {"expert": name},
        KIND,
        edit.get("state_it", iterations),
    )
    (work / "eval.json").write_bytes(edit.get("eval_bytes", b'{"success_rate": 0.5, "mean_body_pos_error_m": 0.05}'))
    (work / "record.json").write_text(json.dumps(rec))
    (work / "train.log").write_text(edit.get("train_log", f"Learning iteration {iterations}/100\n"))
    pack(
        out / f"stage1_{name}.tar.gz",
        {m: work / m for m in ("policy.pt", "state.pt", "eval.json", "record.json", "train.log")},
    )
    m = Manifest.load(out / "MANIFEST.json")
    m.artefacts[Manifest.key(1, name)] = rec
    m.save(out / "MANIFEST.json")
    return out


def snapshot(repo: Path) -> dict[str, bytes]:
    """Every file under ``repo/checkpoints`` (hidden ones too) -> its bytes."""
    ck = repo / "checkpoints"
    return {str(p.relative_to(ck)): p.read_bytes() for p in sorted(ck.rglob("*")) if p.is_file()} if ck.is_dir() else {}


@pytest.fixture()
def repo(tmp_path) -> Path:
    r = tmp_path / "repo"
    (r / "checkpoints").mkdir(parents=True)
    return r


@pytest.fixture()
def committed(repo, tmp_path) -> dict[str, bytes]:
    """hsi committed at iteration 10 (one finished run); returns the checkpoints' bytes."""
    unpack_outputs(build(tmp_path / "v1", iterations=10, runs=[run(1, 10)]), repo, tmp_path / "logs")
    return snapshot(repo)


def refused(folder: Path, repo: Path, match: str) -> str:
    before = snapshot(repo)
    with pytest.raises(ResultError, match=match) as e:
        unpack_outputs(folder, repo, repo.parent / "logs_refused")
    msg = str(e.value)
    assert "\n" not in msg, msg
    assert snapshot(repo) == before  # nothing in checkpoints/ changed (nor was a staged folder left)
    assert not (repo.parent / "logs_refused").exists()
    return msg


# ----------------------------------------------------------------------------------------------- valid results
def test_two_experts_are_applied_with_one_manifest(repo, tmp_path):
    out = build(build(tmp_path / "out", "hsi", 10), "plasticbox", 7)
    lines = unpack_outputs(out, repo, tmp_path / "logs")
    assert lines == [
        f"stage1/hsi: iteration 10, 10 GPU-s, success 50.0%, MPJPE 0.050 m; logs in {tmp_path}/logs/stage1_hsi",
        f"stage1/plasticbox: iteration 7, 10 GPU-s, success 50.0%, MPJPE 0.050 m; logs in {tmp_path}/"
        "logs/stage1_plasticbox",
    ]
    local = Manifest.load(repo / "checkpoints" / "MANIFEST.json")
    assert sorted(local.artefacts) == ["stage1/hsi", "stage1/plasticbox"]
    for name, it in (("hsi", 10), ("plasticbox", 7)):
        d = repo / "checkpoints" / name
        assert sorted(p.name for p in d.iterdir()) == ["eval.json", "policy.pt", "state.pt"]
        assert load_checkpoint(d / "state.pt", KIND)["iteration"] == it == local.get(1, name)["iterations"]
        assert (tmp_path / "logs" / f"stage1_{name}" / "train.log").is_file()
    assert sorted(p.name for p in (repo / "checkpoints").iterdir()) == ["MANIFEST.json", "hsi", "plasticbox"]


def test_an_expert_at_goal_keeps_no_state_and_old_files_go(repo, tmp_path, committed):
    (repo / "checkpoints" / "hsi" / "stray.txt").write_text("x")
    rec = {"at_goal": True, "files": {"policy": "checkpoints/hsi/policy.pt", "eval": "checkpoints/hsi/eval.json"}}
    unpack_outputs(build(tmp_path / "v2", iterations=20, runs=[run(1, 10), run(2, 20)], record=rec), repo)
    assert sorted(p.name for p in (repo / "checkpoints" / "hsi").iterdir()) == ["eval.json", "policy.pt"]
    assert (repo / "runs" / "pipeline" / "stage1_hsi" / "train.log").is_file()  # the default logs folder


def test_exact_reapply_is_already_applied(repo, tmp_path, committed):
    assert unpack_outputs(tmp_path / "v1", repo) == ["stage1/hsi: already applied (iteration 10); nothing changed"]
    assert snapshot(repo) == committed


def test_a_committed_partial_run_is_replaced_by_the_run_that_continues_it(repo, tmp_path):
    unpack_outputs(build(tmp_path / "p", iterations=15, runs=[run(1, 10), run(2, 15, partial=True)]), repo)
    unpack_outputs(build(tmp_path / "f", iterations=30, runs=[run(1, 10), run(3, 30)]), repo)
    assert Manifest.load(repo / "checkpoints" / "MANIFEST.json").get(1, "hsi")["iterations"] == 30


# ----------------------------------------------------------------------------------------------- names, file types
@pytest.mark.parametrize(
    "bad",
    [
        "stage1_.tar.gz",
        "stage1_...tar.gz",
        "stage1_notanexpert.tar.gz",
        "stage2_hsi.tar.gz",
        "stage1_hsi.tar.gz.tar.gz",
    ],
)
def test_bad_archive_names_are_refused(repo, tmp_path, bad):
    out = build(tmp_path / "out")
    (out / "stage1_hsi.tar.gz").rename(out / bad)
    msg = refused(out, repo, "archive name")
    assert msg.startswith(str(out / bad))
    assert sorted(p.name for p in repo.iterdir()) == ["checkpoints"]  # nothing written into the repository root


def test_a_fifo_or_link_as_archive_is_refused_without_hanging(repo, tmp_path):
    out = build(tmp_path / "out")
    good = tmp_path / "good.tar.gz"
    (out / "stage1_hsi.tar.gz").rename(good)
    (out / "stage1_hsi.tar.gz").symlink_to(good)
    refused(out, repo, "not a regular file")
    (out / "stage1_hsi.tar.gz").unlink()
    os.mkfifo(out / "stage1_hsi.tar.gz")
    old = signal.signal(signal.SIGALRM, lambda *_: pytest.fail("opening the FIFO hung"))
    signal.alarm(20)
    try:
        refused(out, repo, "stage1_hsi.tar.gz: not a regular file")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# ----------------------------------------------------------------------------------------------- members
def test_a_member_over_the_size_bound_is_refused(repo, tmp_path, monkeypatch):
    out = build(tmp_path / "out", train_log="x" * 5000)
    monkeypatch.setattr(results, "MAX_MEMBER_BYTES", 4096)
    refused(out, repo, "member 'train.log' declares 5000 bytes")


def test_a_lying_header_is_refused_before_reading(repo, tmp_path):
    out = build(tmp_path / "out")
    info = tarfile.TarInfo("state.pt")
    info.size = 2**40  # a TiB declared, a few bytes sent
    (out / "stage1_hsi.tar.gz").write_bytes(gzip.compress(info.tobuf() + b"\0" * 1024))
    refused(out, repo, r"member 'state.pt' declares 1099511627776 bytes; limits are 67108864")


@pytest.mark.parametrize("member", ["evil.sh", "../policy.pt", ".hidden", "MANIFEST.json", "train.log"])
def test_unknown_unsafe_or_repeated_members_are_refused(repo, tmp_path, member):
    out = build(tmp_path / "out")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar, tarfile.open(out / "stage1_hsi.tar.gz") as old:
        for m in old.getmembers():
            tar.addfile(m, old.extractfile(m))
        info = tarfile.TarInfo(member)
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    (out / "stage1_hsi.tar.gz").write_bytes(buf.getvalue())
    refused(out, repo, "not a flat regular file|not a known result file|'train.log' repeated")


def test_too_many_members_are_refused(repo, tmp_path, monkeypatch):
    monkeypatch.setattr(results, "MAX_MEMBERS", 4)  # the archive has 5
    refused(build(tmp_path / "out"), repo, "more than 4 members")


def test_a_symlink_member_is_refused(repo, tmp_path):
    out = build(tmp_path / "out")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        info = tarfile.TarInfo("policy.pt")
        info.type, info.linkname = tarfile.SYMTYPE, "/etc/passwd"
        tar.addfile(info)
    (out / "stage1_hsi.tar.gz").write_bytes(buf.getvalue())
    refused(out, repo, "member 'policy.pt' is not a flat regular file")


def test_a_text_file_as_policy_is_refused(repo, tmp_path):
    out = build(tmp_path / "out", policy_bytes=b"not a checkpoint\n")
    msg = refused(out, repo, "member policy.pt: checkpoint policy.pt is not readable")
    assert "chip_results_" not in msg  # the member is named, not its temporary copy


@pytest.mark.parametrize("data", [b"[0.5]", b"{not json", b"\xff\xfe"])
def test_an_eval_that_is_not_a_json_object_is_refused(repo, tmp_path, data):
    refused(build(tmp_path / "out", eval_bytes=data), repo, "member eval.json: expected a JSON object")


def test_a_file_the_record_names_must_be_in_the_archive(repo, tmp_path):
    out = build(tmp_path / "out")
    work = tmp_path / "work_out_hsi"
    pack(out / "stage1_hsi.tar.gz", {m: work / m for m in ("policy.pt", "state.pt", "record.json")})
    refused(out, repo, "record field 'files' names 'eval' but the archive has no eval.json")


def test_a_state_of_another_iteration_is_refused(repo, tmp_path):
    refused(
        build(tmp_path / "out", iterations=10, state_it=9),
        repo,
        "member state.pt: iteration 9 is not the record's 'iterations' 10",
    )


def test_a_truncated_archive_is_refused(repo, tmp_path):
    out = build(tmp_path / "out")
    data = (out / "stage1_hsi.tar.gz").read_bytes()
    (out / "stage1_hsi.tar.gz").write_bytes(data[: len(data) // 2])
    refused(out, repo, "stage1_hsi.tar.gz: not a readable archive")


# ----------------------------------------------------------------------------------------------- the record
BAD_RECORDS = {
    "name": ({"name": "plasticbox"}, "record field 'name': expected 'hsi', got 'plasticbox'"),
    "stage": ({"stage": 2}, "record field 'stage': expected 1, got 2"),
    "stage bool": ({"stage": True}, "record field 'stage': expected 1, got True"),
    "iterations": ({"iterations": -3}, "record field 'iterations': expected an int >= 0, got -3"),
    "iterations float": ({"iterations": 10.0}, "record field 'iterations': expected an int >= 0, got 10.0"),
    "gpu_seconds nan": ({"gpu_seconds": float("nan")}, "record field 'gpu_seconds': expected a finite number"),
    "gpu_seconds negative": ({"gpu_seconds": -1}, "record field 'gpu_seconds': expected a finite number >= 0"),
    "runs": ({"runs": "many"}, "record field 'runs': expected a list of objects"),
    "runs items": ({"runs": [1]}, "record field 'runs': expected a list of objects"),
    "at_goal": ({"at_goal": "yes"}, "record field 'at_goal': expected true or false"),
    "eval": ({"eval": [0.5]}, "record field 'eval': expected null or an object"),
    "files outside": ({"files": {"policy": "checkpoints/trashcan/policy.pt"}}, "record field 'files'"),
    "files escape": ({"files": {"policy": "checkpoints/hsi/policy.pt", "state": "../../x"}}, "record field 'files'"),
    "files extra": ({"files": {"policy": "checkpoints/hsi/policy.pt", "x": "checkpoints/hsi/x"}}, "field 'files'"),
    "files no policy": ({"files": {"eval": "checkpoints/hsi/eval.json"}}, "record field 'files'"),
}


@pytest.mark.parametrize("case", list(BAD_RECORDS))
def test_a_bad_record_is_refused_naming_the_field(repo, tmp_path, case):
    edit, match = BAD_RECORDS[case]
    out = build(tmp_path / "out", record=edit)
    msg = refused(out, repo, match.replace("(", r"\(").replace("[", r"\["))
    assert msg.startswith(f"{out / 'stage1_hsi.tar.gz'}: record field ")


def test_the_folder_manifest_record_is_checked_when_the_archive_has_none(repo, tmp_path):
    out = build(tmp_path / "out")
    work = tmp_path / "work_out_hsi"
    pack(out / "stage1_hsi.tar.gz", {m: work / m for m in ("policy.pt", "state.pt", "eval.json")})
    doc = json.loads((out / "MANIFEST.json").read_text())
    doc["artefacts"]["stage1/hsi"]["iterations"] = -3
    (out / "MANIFEST.json").write_text(json.dumps(doc))
    refused(out, repo, "stage1_hsi.tar.gz: record field 'iterations': expected an int >= 0, got -3")


def test_the_exact_message(repo, tmp_path):
    out = build(tmp_path / "out", record={"iterations": -3})
    with pytest.raises(ResultError) as e:
        unpack_outputs(out, repo)
    assert str(e.value) == f"{out}/stage1_hsi.tar.gz: record field 'iterations': expected an int >= 0, got -3"


# ----------------------------------------------------------------------------------------------- never backwards
def test_an_older_folder_after_a_newer_one_is_refused(repo, tmp_path, committed):
    unpack_outputs(build(tmp_path / "v2", iterations=20, runs=[run(1, 10), run(2, 20)]), repo)
    after_v2 = snapshot(repo)
    assert after_v2 != committed
    refused(tmp_path / "v1", repo, r"record field 'iterations': 10 is behind the committed 20")
    assert snapshot(repo) == after_v2


def test_a_forged_history_is_refused(repo, tmp_path, committed):
    forged = build(tmp_path / "forged", iterations=50, runs=[run(7, 50)])  # does not start with the committed run
    refused(forged, repo, r"record field 'runs': does not extend the committed 1 finished run")
    assert snapshot(repo) == committed


# ----------------------------------------------------------------------------------------------- all or nothing
def test_a_corrupt_second_archive_applies_nothing(repo, tmp_path, committed):
    out = build(build(tmp_path / "v2", "hsi", 20, runs=[run(1, 10), run(2, 20)]), "plasticbox", 5, state_it=4)
    refused(out, repo, "stage1_plasticbox.tar.gz: member state.pt")
    assert snapshot(repo) == committed


def test_a_failure_during_the_swaps_restores_every_folder(repo, tmp_path, committed, monkeypatch):
    out = build(build(tmp_path / "v2", "hsi", 20, runs=[run(1, 10), run(2, 20)]), "plasticbox", 5)
    real = os.rename

    def rename(src, dst):  # hsi is swapped in first; the second swap fails
        if Path(dst).name == "plasticbox":
            raise OSError(28, "No space left on device")
        real(src, dst)

    monkeypatch.setattr(results.os, "rename", rename)
    with pytest.raises(WriteFailed, match="No space left on device while applying results; nothing applied"):
        unpack_outputs(out, repo)
    assert snapshot(repo) == committed
    assert sorted(p.name for p in (repo / "checkpoints").iterdir()) == ["MANIFEST.json", "hsi"]


def test_a_failed_manifest_write_restores_every_folder(repo, tmp_path, committed, monkeypatch):
    out = build(build(tmp_path / "v2", "hsi", 20, runs=[run(1, 10), run(2, 20)]), "plasticbox", 5)

    def save(self, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(results.Manifest, "save", save)
    with pytest.raises(OSError):
        unpack_outputs(out, repo)
    assert snapshot(repo) == committed
    assert sorted(p.name for p in (repo / "checkpoints").iterdir()) == ["MANIFEST.json", "hsi"]


def test_the_same_expert_in_two_folders_is_refused(repo, tmp_path):
    a, b = build(tmp_path / "a", iterations=10), build(tmp_path / "b", iterations=12)
    with pytest.raises(ResultError, match="stage1/hsi is also in"):
        apply_results([a, b], repo)
    assert snapshot(repo) == {}


KILLED = """
import os, sys
from pathlib import Path
from chip.pipeline import results
point = sys.argv[3]
if point == "before_manifest":
    results.Manifest.save = lambda self, path: os._exit(9)
else:  # after the manifest: while the old folders are being removed
    results.shutil.rmtree = lambda *a, **k: os._exit(9)
results.unpack_outputs(Path(sys.argv[1]), Path(sys.argv[2]))
"""


@pytest.mark.parametrize("via", ["recover", "unpack"])
@pytest.mark.parametrize("point", ["before_manifest", "after_manifest"])
def test_a_killed_unpack_is_rolled_back_or_finished_by_the_next(repo, tmp_path, committed, point, via):
    out = build(build(tmp_path / "v2", "hsi", 20, runs=[run(1, 10), run(2, 20)]), "plasticbox", 5)
    r = subprocess.run(
        [sys.executable, "-c", KILLED, str(out), str(repo), point],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
    )
    assert r.returncode == 9, r.stderr
    assert any(p.name.startswith(".unpack-") for p in (repo / "checkpoints").iterdir())  # the journal is left
    if via == "recover":
        notes = recover(repo / "checkpoints")
        names = sorted(p.name for p in (repo / "checkpoints").iterdir())
        if point == "before_manifest":
            assert notes[0].startswith("rolled back") and snapshot(repo) == committed
            assert names == ["MANIFEST.json", "hsi"]
        else:
            assert notes[0].startswith("finished") and names == ["MANIFEST.json", "hsi", "plasticbox"]
        return
    lines = unpack_outputs(out, repo)  # the next unpack repairs first, then applies (or finds it applied)
    assert lines[0].startswith("rolled back" if point == "before_manifest" else "finished"), lines
    assert ("already applied" in lines[-1]) == (point == "after_manifest"), lines
    local = Manifest.load(repo / "checkpoints" / "MANIFEST.json")
    for name, it in (("hsi", 20), ("plasticbox", 5)):
        state = load_checkpoint(repo / "checkpoints" / name / "state.pt", KIND)
        assert state["iteration"] == local.get(1, name)["iterations"] == it
    assert sorted(p.name for p in (repo / "checkpoints").iterdir()) == ["MANIFEST.json", "hsi", "plasticbox"]


def test_an_unpack_under_way_is_not_disturbed(repo, tmp_path):
    (repo / "checkpoints" / f".unpack-{os.getppid()}.json").write_text("{}")  # a live pid's transaction
    refused(build(tmp_path / "out"), repo, "another unpack .* is applying results")


# ----------------------------------------------------------------------------------------------- hold, CLI
def hold_tar(folder: Path, target: Path, extra: dict[str, tarfile.TarInfo] | None = None) -> Path:
    with tarfile.open(target, "w") as tar:
        for p in sorted(folder.iterdir()):
            tar.add(p, arcname=p.name)
        for info in (extra or {}).values():
            tar.addfile(info, io.BytesIO(b"x" * info.size))
    return target


def test_a_hold_is_one_transaction(repo, tmp_path, committed):
    c = tmp_path / "collect"
    c.mkdir()
    hold_tar(build(tmp_path / "h_hsi", "hsi", 20, runs=[run(1, 10), run(2, 20)]), c / "hold_hsi.tar")
    hold_tar(build(tmp_path / "h_pb", "plasticbox", 5, state_it=6), c / "hold_plasticbox.tar")
    with pytest.raises(ResultError, match="stage1_plasticbox.tar.gz: member state.pt"):
        unpack_hold(c, repo)
    assert snapshot(repo) == committed  # hsi's valid tar was not applied alone
    hold_tar(build(tmp_path / "h_pb2", "plasticbox", 5), c / "hold_plasticbox.tar")
    lines = unpack_hold(c, repo)
    assert [ln.split(":")[0] for ln in lines] == ["stage1/hsi", "stage1/plasticbox"]
    assert sorted(Manifest.load(repo / "checkpoints" / "MANIFEST.json").artefacts) == [
        "stage1/hsi",
        "stage1/plasticbox",
    ]


def test_a_hold_tar_with_an_unsafe_member_or_name_is_refused(repo, tmp_path, monkeypatch):
    c = tmp_path / "collect"
    c.mkdir()
    link = tarfile.TarInfo("MANIFEST.json")
    link.type, link.linkname = tarfile.SYMTYPE, "/etc/passwd"
    hold_tar(build(tmp_path / "h", "hsi"), c / "hold_hsi.tar", {"link": link})
    with pytest.raises(ResultError, match="member 'MANIFEST.json' is not a flat regular file"):
        unpack_hold(c, repo)
    hold_tar(build(tmp_path / "h"), c / "hold_hsi.tar")
    monkeypatch.setattr(results, "MAX_MEMBER_BYTES", 1000)  # the inner archive is larger
    with pytest.raises(ResultError, match=r"hold_hsi.tar: member 'stage1_hsi.tar.gz' declares \d+ bytes"):
        unpack_hold(c, repo)
    monkeypatch.undo()
    shutil.move(c / "hold_hsi.tar", c / "hold_..tar")
    with pytest.raises(ResultError, match="tar name"):
        unpack_hold(c, repo)
    assert snapshot(repo) == {}


@pytest.mark.parametrize("script", ["pipeline.py", "hold.py"])
def test_cli_unpack_of_a_refused_folder_is_one_error_line(repo, tmp_path, script):
    (repo / "scripts").mkdir()
    (repo / "scripts" / "gpu").symlink_to(ROOT / "scripts" / "gpu")  # the real CLI, run on this repository
    out = build(tmp_path / "out", record={"iterations": -3})
    if script == "hold.py":
        (tmp_path / "c").mkdir()
        out = hold_tar(out, tmp_path / "c" / "hold_hsi.tar").parent
    r = subprocess.run(
        [sys.executable, str(repo / "scripts" / "gpu" / script), "unpack", str(out)],
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1 and r.stdout == "", (r.stdout, r.stderr)
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: ") and "'iterations'" in r.stderr, r.stderr
    assert snapshot(repo) == {}
