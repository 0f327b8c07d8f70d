"""Run planned steps inside a time budget and leave every reached state in ``out`` (≤ 8 files, ≤ 16 MB each).

One step = one stage invocation as a subprocess (``scripts/train.py`` with ``resume=`` from the newest state,
SIGINT at the step's deadline: the stage saves its last finished iteration), then its evaluation
(``scripts/eval.py``). While a step trains, its newest checkpoint is packed into ``out`` every
``save_every_s`` seconds together with an updated ``MANIFEST.json``, so a command killed at its time limit
loses at most that much work. ``chip.pipeline.results`` validates such a folder and applies it to
``checkpoints/``.

Files of artefact ``stage1/<expert>`` after unpacking: ``checkpoints/<expert>/{policy.pt, eval.json}``, and
``state.pt`` (compact, ``chip.pipeline.state``) while the expert is below goal.
"""

from __future__ import annotations

import datetime
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from chip.pipeline.manifest import MANIFEST_FILE, Manifest
from chip.pipeline.plan import Step, plan, stage1_at_goal
from chip.pipeline.state import archive_name, checkpoint_iteration, compact_state, pack
from chip.utils.checkpoint import CheckpointError

STAGE1_KIND = "chip.stage1"
MAX_OUT_FILES = 8  # what one device call brings back
MAX_OUT_BYTES = 16 * 2**20
RECORD_FILE = "record.json"  # inside each archive: the manifest record of what the archive holds


@dataclass
class RunnerConfig:
    repo: Path  # repository root (scripts/, checkpoints/)
    out: Path  # what comes back: MANIFEST.json + one archive per step
    work: Path  # scratch: run dirs with full checkpoints (kept between calls on a warm host)
    corpus: str = "data/corpus"
    device: str = "cuda"
    num_envs: int = 4096
    budget_s: float = 540.0  # wall seconds for this whole invocation
    max_step_s: float = 0.0  # 0: a step may use all that is left
    eval_reserve_s: float = 100.0  # kept free after training for the evaluation
    min_step_s: float = 90.0  # do not start a step with less training time than this
    save_every_s: float = 60.0
    max_expert_gpu_s: float = 3600.0
    only: tuple[str, ...] = ()
    skip: tuple[str, ...] = ()
    restart: tuple[str, ...] = ()  # step keys allowed to start over although a policy without a state is committed
    train_args: tuple[str, ...] = ()  # extra train.py overrides
    commit: str = ""
    device_name: str = ""
    python: str = sys.executable
    log: list[str] = field(default_factory=list)

    @property
    def checkpoints(self) -> Path:
        return self.repo / "checkpoints"


def say(cfg: RunnerConfig, msg: str) -> None:
    line = f"[pipeline {datetime.datetime.now().strftime('%H:%M:%S')}] {msg}"
    cfg.log.append(line)
    print(line, flush=True)


def newest_model(run_dir: Path) -> Path | None:
    """The ``model_<it>.pt`` with the highest iteration in ``run_dir``."""
    models = [(int(p.stem.split("_")[1]), p) for p in run_dir.glob("model_*.pt") if p.stem.split("_")[1].isdigit()]
    return max(models)[1] if models else None


def resume_source(cfg: RunnerConfig, step: Step, run_dir: Path) -> Path | None:
    """The newest state of ``step``: this host's full checkpoint if at least as new as the committed state."""
    committed = cfg.checkpoints / step.name / "state.pt"
    local = newest_model(run_dir)
    if local is not None and committed.is_file():
        try:
            return local if checkpoint_iteration(local, STAGE1_KIND) >= checkpoint_iteration(committed, STAGE1_KIND) \
                else committed  # fmt: skip
        except CheckpointError:
            return committed
    return local or (committed if committed.is_file() else None)


def eval_figures(report: dict) -> dict:
    """The manifest's summary of a Stage-I eval JSON."""
    return {"success_rate": report["success_rate"], "mpjpe_m": report["mean_body_pos_error_m"],
            "anchor_m": report.get("mean_anchor_error_m"), "fall_rate": report.get("fall_rate"),
            "num_clips": report.get("num_clips"), "horizon_s": report.get("horizon_s"),
            "iteration": report.get("iteration"), "terminations": report.get("terminations")}  # fmt: skip


def _stop(proc: subprocess.Popen, grace_s: float = 60.0) -> int:
    """SIGINT (the stage saves its last finished iteration), then SIGKILL after ``grace_s``."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


class Stage1Step:
    """Train one expert for a slice of the budget, evaluate it, pack policy + compact state + eval + logs."""

    def __init__(self, cfg: RunnerConfig, step: Step, manifest: Manifest):
        self.cfg, self.step, self.manifest = cfg, step, manifest
        self.run_dir = cfg.work / "runs" / step.name
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = cfg.work / f"train_{step.name}.log"
        self.eval_path = cfg.work / f"eval_{step.name}.json"
        self.state_path = cfg.work / f"state_{step.name}.pt"
        self.archive = cfg.out / archive_name(1, step.name)
        self.packed_model: Path | None = None

    def command(self, resume: Path | None) -> list[str]:
        c = self.cfg
        cmd = [c.python, str(c.repo / "scripts" / "train.py"), "stage=1", f"expert={self.step.name}",
               f"device={c.device}", f"num_envs={c.num_envs}", "max_iterations=1000000", "save_interval=25",
               f"run_dir={self.run_dir}", f"corpus={c.corpus}"]  # fmt: skip
        return cmd + ([f"resume={resume}"] if resume else []) + list(c.train_args)

    def snapshot(self, t0: float, it0: int, cmd: list[str], report: dict | None = None, partial: bool = True,
                 train_seconds: float | None = None) -> None:  # fmt: skip
        """Pack the newest state (and eval) into ``out``, then write the manifest there. The archive carries its
        own manifest record (``record.json``): a kill between the two writes leaves an archive newer than the
        manifest, and ``chip.pipeline.results`` takes the archive's record, which describes exactly what it holds."""
        model = newest_model(self.run_dir)
        if model is not None and model != self.packed_model:
            compact_state(model, self.state_path, STAGE1_KIND)
            self.packed_model = model
        if self.packed_model is None:
            return
        rec = self.record(t0, it0, cmd, report, partial, train_seconds)
        record_path = self.cfg.work / f"record_{self.step.name}.json"
        record_path.write_text(json.dumps(rec, indent=1) + "\n")
        files = {"policy.pt": self.run_dir / "policy.pt", "state.pt": self.state_path, "train.log": self.log_path,
                 "config_history.yaml": self.run_dir / "config_history.yaml", RECORD_FILE: record_path}  # fmt: skip
        if report is not None:
            files["eval.json"] = self.eval_path
        if not partial:
            files.update({f"tb_{p.name}": p for p in self.run_dir.glob("events.out.tfevents.*")})
        pack(self.archive, files)
        self.manifest.save(self.cfg.out / MANIFEST_FILE)

    def run(self, train_s: float) -> None:
        c, e = self.cfg, self.step.name
        resume = resume_source(c, self.step, self.run_dir)
        it0 = checkpoint_iteration(resume, STAGE1_KIND) if resume else -1
        cmd = self.command(resume)
        say(c, f"stage1/{e}: {self.step.why}; training {train_s:.0f} s from "
               f"{'iteration ' + str(it0) + ' (' + str(resume) + ')' if resume else 'scratch'}")  # fmt: skip
        t0 = time.time()
        with open(self.log_path, "a") as log:
            proc = subprocess.Popen(cmd, cwd=c.repo, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            deadline = t0 + train_s
            while proc.poll() is None and time.time() < deadline:
                try:
                    proc.wait(min(c.save_every_s, max(0.1, deadline - time.time())))
                except subprocess.TimeoutExpired:
                    self.snapshot(t0, it0, cmd)
            rc = _stop(proc)
        train_seconds = time.time() - t0
        say(c, f"stage1/{e}: training stopped (rc {rc}) after {train_seconds:.0f} s")
        report = self.evaluate()
        self.snapshot(t0, it0, cmd, report, partial=False, train_seconds=train_seconds)

    def evaluate(self) -> dict | None:
        c, e = self.cfg, self.step.name
        if not (self.run_dir / "policy.pt").is_file():
            say(c, f"stage1/{e}: no policy.pt written; nothing to evaluate")
            return None
        cmd = [c.python, str(c.repo / "scripts" / "eval.py"), "stage=1", f"expert={e}",
               f"checkpoint={self.run_dir / 'policy.pt'}", f"device={c.device}", f"corpus={c.corpus}",
               f"output={self.eval_path}"]  # fmt: skip
        self.eval_path.unlink(missing_ok=True)
        t0 = time.time()
        with open(self.log_path, "a") as log:
            try:
                rc = subprocess.run(cmd, cwd=c.repo, stdout=log, stderr=subprocess.STDOUT,
                                    timeout=c.eval_reserve_s).returncode  # fmt: skip
            except subprocess.TimeoutExpired:
                rc = "timeout"
        if not self.eval_path.is_file():
            say(c, f"stage1/{e}: evaluation failed (rc {rc}); see train.log in the archive")
            return None
        report = json.loads(self.eval_path.read_text())
        report["_eval_seconds"] = round(time.time() - t0, 1)
        f = eval_figures(report)
        say(c, f"stage1/{e}: eval {f['success_rate']:.1%} success, MPJPE {f['mpjpe_m']:.3f} m over "
               f"{f['num_clips']} clips ({report['_eval_seconds']:.0f} s)")  # fmt: skip
        return report

    def record(self, t0: float, it0: int, cmd: list[str], report: dict | None, partial: bool,
               train_seconds: float | None = None) -> dict:  # fmt: skip
        """Update the manifest record of this step in memory (a partial run is replaced by the next); returns it."""
        c, e = self.cfg, self.step.name
        it = checkpoint_iteration(self.packed_model, STAGE1_KIND)
        rec = self.manifest.entry(1, e)
        if rec["runs"] and rec["runs"][-1].get("partial"):
            rec["gpu_seconds"] = round(rec["gpu_seconds"] - rec["runs"][-1]["gpu_seconds"], 1)
            rec["runs"].pop()
        seconds = (time.time() - t0) if train_seconds is None else train_seconds + (report or {}).get("_eval_seconds", 0)
        run = {"commit": c.commit, "device": c.device_name, "command": " ".join(["python", str(Path(cmd[1]).relative_to(c.repo)), *cmd[2:]]), "started": datetime.datetime.fromtimestamp(t0).isoformat(
               timespec="seconds"), "gpu_seconds": round(seconds, 1), "iterations_from": it0 + 1,
               "iterations_to": it, "num_envs": c.num_envs, "partial": partial}  # fmt: skip
        self.manifest.record_run(1, e, run, iterations=it)
        base = f"checkpoints/{e}"
        rec["files"] = {"policy": f"{base}/policy.pt", "state": f"{base}/state.pt"}
        if report is not None:
            rec["eval"] = eval_figures(report)
            rec["eval"]["command"] = f"python scripts/eval.py stage=1 expert={e} checkpoint={base}/policy.pt " \
                                     f"device={c.device}"  # fmt: skip
            rec["files"]["eval"] = f"{base}/eval.json"
        elif not partial:
            rec["eval"] = None  # the policy changed: an older evaluation no longer describes it
            rec["files"].pop("eval", None)
        rec["at_goal"] = stage1_at_goal(rec["eval"])
        if rec["at_goal"]:
            rec["files"].pop("state")
        return rec


def run_pipeline(cfg: RunnerConfig) -> Manifest:
    """Run planned steps until the budget is spent; ``cfg.out`` holds the manifest and one archive per step."""
    start = time.time()
    cfg.out.mkdir(parents=True, exist_ok=True)
    cfg.work.mkdir(parents=True, exist_ok=True)
    manifest = Manifest.load(cfg.checkpoints / MANIFEST_FILE)
    manifest.save(cfg.out / MANIFEST_FILE)
    done: set[str] = set()
    while True:
        steps, notes = plan(manifest, cfg.max_expert_gpu_s, cfg.only, cfg.skip)
        for n in notes:
            say(cfg, n)
        steps = [s for s in steps if s.key not in done]  # one slice per step and invocation
        left = cfg.budget_s - (time.time() - start) - cfg.eval_reserve_s - 15.0
        if not steps:
            say(cfg, "nothing left to run")
            break
        if left < cfg.min_step_s:
            say(cfg, f"budget spent ({left:.0f} s of training time left < {cfg.min_step_s:.0f}); next: {steps[0].key}"
                     f" ({steps[0].why})")  # fmt: skip
            break
        step = steps[0]
        if len(done) + 2 >= MAX_OUT_FILES:  # MANIFEST.json + pipeline.log + one archive per step
            say(cfg, f"out would exceed {MAX_OUT_FILES} files; next: {step.key}")
            break
        if step.stage != 1:
            say(cfg, f"{step.key}: {step.why}; Stage {step.stage} steps are not run by this runner yet "
                     "(scripts/train.py stage=2/3 by hand; docs/pipeline.md)")  # fmt: skip
            done.add(step.key)
            continue
        runner = Stage1Step(cfg, step, manifest)
        committed = (manifest.get(1, step.name) or {}).get("files", {}).get("policy")
        if committed and resume_source(cfg, step, runner.run_dir) is None and step.key not in cfg.restart:
            say(cfg, f"{step.key}: the committed policy has no resumable state, and a fresh run would replace it "
                     f"with a policy trained from scratch; skipped (RESTART={step.key} starts over)")  # fmt: skip
            done.add(step.key)
            continue
        runner.run(min(left, cfg.max_step_s) if cfg.max_step_s > 0 else left)
        done.add(step.key)
    (cfg.out / "pipeline.log").write_text("\n".join(cfg.log) + "\n")
    for p in cfg.out.iterdir():
        if p.is_file() and p.stat().st_size > MAX_OUT_BYTES:
            say(cfg, f"warning: {p.name} is {p.stat().st_size / 2**20:.1f} MB > 16 MB and will not come back")
    return manifest

