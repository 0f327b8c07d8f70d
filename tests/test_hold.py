"""A GPU hold (chip/pipeline/hold.py): detached runners, several experts at once, collects, unpack.

The runners are the real ``scripts/gpu/pipeline.py run``; the stages are the stand-ins of test_pipeline (they
save a checkpoint every few iterations and stop on SIGINT, saving their last iteration).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tarfile
import textwrap
import time
from pathlib import Path

import pytest

from chip.pipeline.hold import HoldConfig, collect, running, start, unpack_hold
from chip.pipeline.manifest import Manifest
from chip.utils.checkpoint import load_checkpoint
from tests.test_pipeline import FAKE_TRAIN, fake_repo  # noqa: F401 (a fixture)

ROOT = Path(__file__).resolve().parents[1]
# the stand-in stage without a SIGINT handler of its own: it stops on SIGINT only where SIGINT is at its default
# (Python's KeyboardInterrupt), so it tells whether the hold gave its runners SIGINT back when started ignoring it
FAKE_TRAIN_DEFAULT_SIGINT = (
    FAKE_TRAIN.replace("signal.signal(signal.SIGINT, on_int)\n", "")
    .replace("while it < last", "try:\n  while it < last")
    .replace(
        "    time.sleep(0.05); it += 1\n    if it % 5 == 4: save(it)",
        "      time.sleep(0.05); it += 1\n      if it % 5 == 4: save(it)\nexcept KeyboardInterrupt:\n  on_int()",
    )
)


@pytest.fixture()
def hold_repo(fake_repo):  # noqa: F811 (the fixture imported above)
    """test_pipeline's stand-in repo, with the stage that has no SIGINT handler and the real runner CLI."""
    (fake_repo / "scripts" / "train.py").write_text(textwrap.dedent(FAKE_TRAIN_DEFAULT_SIGINT))
    (fake_repo / "scripts" / "gpu").symlink_to(ROOT / "scripts" / "gpu")  # run from this repo
    return fake_repo


def hold_env() -> dict[str, str]:
    return {
        "PYTHONPATH": str(ROOT),
        "DEVICE": "cpu",
        "NUM_ENVS": "2",
        "SAVE_EVERY_S": "0.5",
        "EVAL_RESERVE_S": "5",
        "MIN_STEP_S": "1",
        "FAKE_ITERS": "100000",
        "CHIP_COMMIT": "abc1234",
    }


def start_ignoring_sigint(cfg: HoldConfig) -> dict:
    """``start`` from a process that has SIGINT ignored (what a background ``&`` start gives)."""
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return start(cfg)
    finally:
        signal.signal(signal.SIGINT, old)


def stop_all(info: dict) -> None:
    for r in info["runners"].values():
        try:
            os.killpg(r["pid"], signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_detached_hold_trains_two_experts_until_the_deadline(hold_repo, tmp_path, monkeypatch):
    for k, v in hold_env().items():
        monkeypatch.setenv(k, v)
    hold_dir = tmp_path / "hold"
    hold_dir.mkdir()
    (hold_dir / "t0").write_text(f"{time.time():.0f}\n")
    cfg = HoldConfig(
        repo=hold_repo,
        hold_dir=hold_dir,
        experts=("hsi", "plasticbox"),
        hold_s=60.0,
        end_margin_s=4.0,
        stagger_s=0.0,
        min_budget_s=5.0,
    )
    info = start_ignoring_sigint(cfg)
    try:
        with pytest.raises(RuntimeError, match="started already"):
            start(cfg)  # training is never restarted within a hold
        out = hold_dir / "out"
        for _ in range(300):  # until both runners packed a first snapshot (CI's machine may be slow)
            if all((out / e / f"stage1_{e}.tar.gz").is_file() for e in ("hsi", "plasticbox")):
                break
            time.sleep(0.1)
        lines = collect(hold_dir, tmp_path / "c1", wait_s=0.0)
        assert sorted(running(hold_dir)) == ["hsi", "plasticbox"], lines  # still training after the call
        assert sorted(p.name for p in (tmp_path / "c1").iterdir()) == [
            "hold.log",
            "hold_hsi.tar",
            "hold_plasticbox.tar",
        ]
        for e in ("hsi", "plasticbox"):
            assert any(f"{e}: running, snapshot" in ln for ln in lines), lines
            with tarfile.open(tmp_path / "c1" / f"hold_{e}.tar") as t:
                assert {"MANIFEST.json", f"stage1_{e}.tar.gz"} <= set(t.getnames())
        # the second collect waits for the runners, which stop their stages by SIGINT at the deadline
        lines = collect(hold_dir, tmp_path / "c2", wait_s=90.0)
        assert running(hold_dir) == [], lines
    finally:
        stop_all(info)
    got = unpack_hold(tmp_path / "c2", hold_repo)
    assert len(got) == 2, got
    local = Manifest.load(hold_repo / "checkpoints" / "MANIFEST.json")
    its = {}
    for e in ("hsi", "plasticbox"):
        rec = local.get(1, e)
        assert rec is not None and rec["eval"] is not None and not rec["runs"][-1]["partial"], rec
        state = load_checkpoint(hold_repo / "checkpoints" / e / "state.pt", "chip.stage1")
        assert state["iteration"] == rec["iterations"]
        its[e] = rec["iterations"]
        # the stage obeyed the runner's SIGINT although the hold was started with SIGINT ignored: it ran
        # about (budget - eval reserve - packing) seconds at 20 iterations/s, not to its own 120-s end
        log = (tmp_path / "hold" / "work" / f"train_{e}.log").read_text()
        assert "RESUME none" in log
    assert all(100 < it < 1500 for it in its.values()), its


def test_collect_refuses_a_host_without_a_hold(tmp_path):
    with pytest.raises(FileNotFoundError, match="no hold was started"):
        collect(tmp_path / "nohold", tmp_path / "out", wait_s=0.0)


def test_hold_cli_collect_on_a_host_without_a_hold_is_one_line(hold_repo, tmp_path):
    env = dict(os.environ, **hold_env(), HOLD_DIR=str(tmp_path / "h"))
    r = subprocess.run(
        [sys.executable, str(hold_repo / "scripts" / "gpu" / "hold.py"), "collect", "0"],
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and "no hold was started" in r.stderr


def test_train_progress_reads_the_newest_rsl_rl_report(tmp_path):
    from chip.pipeline.hold import train_progress

    log = tmp_path / "train.log"
    log.write_text(
        "\x1b[1m Learning iteration 12/100 \x1b[0m\n   Steps per second: 123456 \n Mean episode length: 40.50\n"
        "\x1b[1m Learning iteration 13/100 \x1b[0m\n   Steps per second: 120000 \n"
    )
    assert train_progress(log) == {"iteration": 13.0, "steps_per_s": 120000.0, "episode_length": 40.5}
    assert train_progress(tmp_path / "missing.log") == {}
