"""Run planned steps inside a time budget and leave every reached state in ``out`` (≤ 8 files, ≤ 16 MB each).

One step = one stage invocation as a subprocess (``scripts/train.py`` with ``resume=`` from the newest state,
SIGINT at the step's deadline: the stage saves its last finished iteration), then its evaluation
(``scripts/eval.py``). While a step trains, its newest checkpoint is packed into ``out`` every
``save_every_s`` seconds together with an updated ``MANIFEST.json``, so a command killed at its time limit
loses at most that much work. ``chip.pipeline.results`` validates such a folder and applies it to
``checkpoints/``.

Files of artefact ``stage1/<expert>`` after unpacking: ``checkpoints/<expert>/{policy.pt, eval.json}``, and
``state.pt`` (compact, ``chip.pipeline.state``) while the expert is below goal.

Stage II and the Stage-III tasks (``PartsStep``): their compact state (optimiser moments dropped) is both the
resumable state and what the next stage reads; too large for one returned file, it is split
(``chip.pipeline.parts``) into flat files ``stage<k>_<name>.state.pt.part000`` … of ``out``, its index
``state.pt.parts.json`` inside the step's archive. When the parts would not fit what a call brings back
(``MAX_OUT_FILES`` files, ``MAX_OUT_TOTAL`` bytes) the weights are stored in bfloat16 (normaliser statistics
float32) and the record's ``state_dropped`` says so. Committed: ``checkpoints/stage2/`` and
``checkpoints/stage3/<task>/`` hold the parts, the index and ``eval.json``.

Baselines (``BaselineStep``, issue 31 §5): ``baseline/tokenhsi-<task>`` and ``baseline/maskedmimic`` after the
Stage-III tasks, stored like a Stage-II/III step (parts of their weights, every optimiser's moments dropped) under
``checkpoints/baseline/<name>/`` with one ``eval_<task>.json`` per task. The baselines have no ``resume=``: a
baseline step starts from scratch and runs only when this invocation can give it its whole budget (CHIP's
training seconds, ``chip.pipeline.plan.chip_budget_s``) in one run, trained exactly that long; a run cut off
(killed call, machine taken back) leaves a partial record and is planned again from scratch.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from chip.pipeline import parts
from chip.pipeline.manifest import MANIFEST_FILE, Manifest
from chip.pipeline.plan import (
    BASELINE,
    BASELINES,
    STAGE2_GOAL,
    Step,
    baseline_status,
    plan,
    stage1_at_goal,
    stage3_at_goal,
)
from chip.pipeline.state import (
    META_KEYS,
    archive_name,
    checkpoint_iteration,
    compact_state,
    compact_weights,
    pack,
)
from chip.utils.checkpoint import CheckpointError, atomic_write_bytes, load_checkpoint, save_checkpoint

STAGE1_KIND = "chip.stage1"
KINDS = {1: STAGE1_KIND, 2: "chip.stage2", 3: "chip.stage3"}


def kind_of(stage: int | str, name: str) -> str:
    """The checkpoint kind of artefact (stage, name); a baseline's is its method's (``chip.baselines.KINDS``)."""
    if stage == BASELINE:
        from chip.baselines import KINDS as BASELINE_KINDS  # names only: chip.baselines imports nothing heavy

        return BASELINE_KINDS[BASELINES[name].method]
    return KINDS[stage]


MAX_OUT_FILES = 8  # what one device call brings back
MAX_OUT_BYTES = 16 * 2**20
MAX_OUT_TOTAL = 64 * 2**20
ARCHIVE_ROOM = 2 * 2**20  # kept free beside the parts for the step's archive (record, eval, logs)
INDEX_MEMBER = "state.pt.parts.json"  # in a Stage-II/III archive: the parts index of its compact state
RECORD_FILE = "record.json"  # inside each archive: the manifest record of what the archive holds


def train_command(c: RunnerConfig, run_dir: Path, stage: str, *args: str, resume: Path | None = None) -> list[str]:
    """``python scripts/train.py stage=STAGE ARGS`` of a runner step: iterations unbounded (the hold's clock ends the
    run), a checkpoint every 25, ``resume=`` when continuing, the runner's ``TRAIN_ARGS`` last."""
    common = [f"device={c.device}", f"num_envs={c.num_envs}", "max_iterations=1000000", "save_interval=25"]
    cmd = [c.python, str(c.repo / "scripts" / "train.py"), f"stage={stage}", *args, *common, f"run_dir={run_dir}"]
    return cmd + ([f"resume={resume}"] if resume else []) + list(c.train_args)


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
    eval_args: tuple[str, ...] = ()  # extra eval.py overrides of the baselines' evaluations (EVAL_ARGS)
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
            return (
                local
                if checkpoint_iteration(local, STAGE1_KIND) >= checkpoint_iteration(committed, STAGE1_KIND)
                else committed
            )
        except CheckpointError:
            return committed
    return local or (committed if committed.is_file() else None)


def eval_figures(report: dict) -> dict:
    """The manifest's summary of a Stage-I eval JSON."""
    return {
        "success_rate": report["success_rate"],
        "mpjpe_m": report["mean_body_pos_error_m"],
        "anchor_m": report.get("mean_anchor_error_m"),
        "fall_rate": report.get("fall_rate"),
        "num_clips": report.get("num_clips"),
        "horizon_s": report.get("horizon_s"),
        "iteration": report.get("iteration"),
        "terminations": report.get("terminations"),
    }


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
        self.archive = cfg.out / archive_name(step.stage, step.name)
        self.record_path = cfg.work / f"record_{step.name}.json"
        self.packed_model: Path | None = None
        self.kind = STAGE1_KIND

    def resume(self) -> Path | None:
        return resume_source(self.cfg, self.step, self.run_dir)

    def command(self, resume: Path | None) -> list[str]:
        return train_command(
            self.cfg, self.run_dir, "1", f"expert={self.step.name}", f"corpus={self.cfg.corpus}", resume=resume
        )

    def snapshot(
        self,
        t0: float,
        it0: int,
        cmd: list[str],
        report: dict | None = None,
        partial: bool = True,
        train_seconds: float | None = None,
    ) -> None:
        """Pack the newest state (and eval) into ``out``, then write the manifest there. The archive carries its
        own manifest record (``record.json``): a kill between the two writes leaves an archive newer than the
        manifest, and ``chip.pipeline.results`` takes the archive's record, which describes exactly what it holds."""
        model = newest_model(self.run_dir)
        if model is not None and model != self.packed_model and self.pack_state(model):
            self.packed_model = model
        if self.packed_model is None:
            return
        rec = self.record(t0, it0, cmd, report, partial, train_seconds)
        self.record_path.write_text(json.dumps(rec, indent=1) + "\n")
        files = {
            **self.state_members(),
            "train.log": self.log_path,
            RECORD_FILE: self.record_path,
            "config_history.yaml": self.run_dir / "config_history.yaml",
        }
        if report is not None:
            files.update(self.eval_members(report))
        if not partial:
            files.update({f"tb_{p.name}": p for p in self.run_dir.glob("events.out.tfevents.*")})
        pack(self.archive, files)
        self.manifest.save(self.cfg.out / MANIFEST_FILE)

    def pack_state(self, model: Path) -> bool:
        """Turn the newest full checkpoint into what the archive carries; False when it cannot be packed."""
        compact_state(model, self.state_path, STAGE1_KIND)
        return True

    def eval_members(self, report: dict) -> dict[str, Path]:
        """Archive members of the evaluation."""
        return {"eval.json": self.eval_path}

    def state_members(self) -> dict[str, Path]:
        """Archive members of the packed state."""
        return {"policy.pt": self.run_dir / "policy.pt", "state.pt": self.state_path}

    def run(self, train_s: float) -> None:
        c, e = self.cfg, self.step.key
        resume = self.resume()
        it0 = checkpoint_iteration(resume, self.kind) if resume else -1
        cmd = self.command(resume)
        say(
            c,
            f"{e}: {self.step.why}; training {train_s:.0f} s from "
            f"{'iteration ' + str(it0) + ' (' + str(resume) + ')' if resume else 'scratch'}",
        )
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
        say(c, f"{e}: training stopped (rc {rc}) after {train_seconds:.0f} s")
        report = self.evaluate()
        self.snapshot(t0, it0, cmd, report, partial=False, train_seconds=train_seconds)

    def eval_command(self, model: Path) -> list[str]:
        c = self.cfg
        return [
            c.python,
            str(c.repo / "scripts" / "eval.py"),
            "stage=1",
            f"expert={self.step.name}",
            f"checkpoint={model}",
            f"device={c.device}",
            f"corpus={c.corpus}",
            f"output={self.eval_path}",
        ]

    def eval_model(self) -> Path | None:
        """The checkpoint the evaluation reads (Stage I: ``policy.pt``; II/III: the newest ``model_<it>.pt``)."""
        if self.step.stage != 1:
            return newest_model(self.run_dir)
        return self.run_dir / "policy.pt" if (self.run_dir / "policy.pt").is_file() else None

    def figures(self, report: dict) -> dict:
        return eval_figures(report)

    def describe(self, f: dict) -> str:
        return f"{f['success_rate']:.1%} success, MPJPE {f['mpjpe_m']:.3f} m over {f['num_clips']} clips"

    def at_goal(self, ev: dict | None) -> bool:
        return stage1_at_goal(ev)

    def evaluate(self) -> dict | None:
        c, e = self.cfg, self.step.key
        model = self.eval_model()
        if model is None:
            say(c, f"{e}: no checkpoint written; nothing to evaluate")
            return None
        report = self.eval_report(self.eval_command(model), self.eval_path, "evaluation")
        if report is not None:
            say(c, f"{e}: eval {self.describe(self.figures(report))} ({report['_eval_seconds']:.0f} s)")
        return report

    def eval_report(self, cmd: list[str], path: Path, what: str) -> dict | None:
        """Run the eval command ``cmd`` (within ``eval_reserve_s``, its output in the step's log) that writes
        ``path``; the report with its ``_eval_seconds`` and ``_command``, or None (said) without one."""
        c = self.cfg
        path.unlink(missing_ok=True)
        t0 = time.time()
        with open(self.log_path, "a") as log:
            try:
                rc = subprocess.run(
                    cmd, cwd=c.repo, stdout=log, stderr=subprocess.STDOUT, timeout=c.eval_reserve_s
                ).returncode
            except subprocess.TimeoutExpired:
                rc = "timeout"
        if not path.is_file():
            say(c, f"{self.step.key}: {what} failed (rc {rc}); see train.log in the archive")
            return None
        report = json.loads(path.read_text())
        report["_eval_seconds"] = round(time.time() - t0, 1)
        report["_command"] = " ".join(["python", "scripts/eval.py", *cmd[2:]])
        return report

    def run_entry(
        self,
        t0: float,
        it0: int,
        cmd: list[str],
        eval_seconds: float,
        partial: bool,
        train_seconds: float | None,
        it: int,
    ) -> dict:
        """One manifest run: ``gpu_seconds`` = training + evaluation wall, ``train_seconds`` = training alone (so far,
        for a partial run): the baselines' budgets are CHIP's training seconds (``chip.pipeline.plan``)."""
        c = self.cfg
        train = (time.time() - t0) if train_seconds is None else train_seconds
        return {
            "commit": c.commit,
            "device": c.device_name,
            "command": " ".join(["python", str(Path(cmd[1]).relative_to(c.repo)), *cmd[2:]]),
            "started": datetime.datetime.fromtimestamp(t0).isoformat(timespec="seconds"),
            "gpu_seconds": round(train + (eval_seconds if train_seconds is not None else 0), 1),
            "train_seconds": round(train, 1),
            "iterations_from": it0 + 1,
            "iterations_to": it,
            "num_envs": c.num_envs,
            "partial": partial,
        }

    def record(
        self,
        t0: float,
        it0: int,
        cmd: list[str],
        report: dict | None,
        partial: bool,
        train_seconds: float | None = None,
    ) -> dict:
        """Update the manifest record of this step in memory (a partial run is replaced by the next); returns it."""
        c, e, stage = self.cfg, self.step.name, self.step.stage
        it = checkpoint_iteration(self.packed_model, self.kind)
        rec = self.manifest.entry(stage, e)
        if rec["runs"] and rec["runs"][-1].get("partial"):
            rec["gpu_seconds"] = round(rec["gpu_seconds"] - rec["runs"][-1]["gpu_seconds"], 1)
            rec["runs"].pop()
        run = self.run_entry(t0, it0, cmd, (report or {}).get("_eval_seconds", 0), partial, train_seconds, it)
        self.manifest.record_run(stage, e, run, iterations=it)
        if stage == 1:
            base = f"checkpoints/{e}"
            rec["files"] = {"policy": f"{base}/policy.pt", "state": f"{base}/state.pt"}
        else:  # the compact state is the resumable state and what the next stage reads
            base = committed_dir(stage, e)
            rec["files"] = {"policy": f"{base}/{parts.index_name(state_stem(stage, e))}"}
            rec["state_dropped"] = list(self.dropped)
        if report is not None:
            rec["eval"] = self.figures(report)
            rec["eval"]["command"] = (
                (f"python scripts/eval.py stage=1 expert={e} checkpoint={base}/policy.pt device={c.device}")
                if stage == 1
                else report["_command"].replace(str(self.eval_model()), rec["files"]["policy"])
            )
            rec["files"]["eval"] = f"{base}/eval.json"
        elif not partial:
            rec["eval"] = None  # the policy changed: an older evaluation no longer describes it
            rec["files"].pop("eval", None)
        rec["at_goal"] = self.at_goal(rec["eval"])
        if rec["at_goal"] and stage == 1:
            rec["files"].pop("state")
        return rec


# ----------------------------------------------------------------------------------------------- Stage II / III
def committed_dir(stage: int | str, name: str) -> str:
    """Where artefact (stage, name) of Stage II/III or a baseline lives, relative to the repository root."""
    if stage == BASELINE:
        return f"checkpoints/baseline/{name}"
    return "checkpoints/stage2" if stage == 2 else f"checkpoints/stage3/{name}"


def state_stem(stage: int | str, name: str) -> str:
    """The file name whose parts hold the compact state of (stage, name): ``stage2_stage2.state.pt``,
    ``baseline_maskedmimic.state.pt``."""
    return archive_name(stage, name).removesuffix(".tar.gz") + ".state.pt"


def _weight_fields(ckpt: dict) -> list[str]:
    return [
        k
        for k, v in ckpt.items()
        if k.endswith("_state_dict") and not k.endswith("optimizer_state_dict") and isinstance(v, dict)
    ]


def to_bf16_state(path: Path, kind: str) -> Path:
    """Rewrite the checkpoint ``path`` with its weights (every ``*_state_dict`` but the optimiser's) in bfloat16
    (``parts.to_bfloat16``: normaliser statistics stay float32), marked ``weights_dtype: "bfloat16"``."""
    ckpt = load_checkpoint(path, kind)
    state = {k: v for k, v in ckpt.items() if k not in META_KEYS and k != "content_sha256"}
    state.update({f: parts.to_bfloat16(ckpt[f]) for f in _weight_fields(ckpt)}, weights_dtype="bfloat16")
    return save_checkpoint(path, state, ckpt["config"], kind, int(ckpt["iteration"]))


def materialise(index: Path, dest: Path, kind: str) -> Path:
    """Join the parts of ``index`` (every part and the whole verified) into ``dest`` and load it as ``kind``; a
    bfloat16 state is written back with float32 weights. ``PartsError`` / ``CheckpointError`` (one line) if not."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = parts.join(index, dest.with_name(dest.name + ".joined"))
    ckpt = load_checkpoint(tmp, kind)
    if ckpt.get("weights_dtype") == "bfloat16":
        state = {k: v for k, v in ckpt.items() if k not in META_KEYS and k != "content_sha256"}
        state.update({f: parts.to_float32(ckpt[f]) for f in _weight_fields(ckpt)}, weights_dtype="float32")
        save_checkpoint(dest, state, ckpt["config"], kind, int(ckpt["iteration"]))
        tmp.unlink()
    else:
        os.replace(tmp, dest)
    return dest


def stage2_figures(report: dict) -> dict:
    """The manifest's summary of a Stage-II eval JSON (student vs teachers over all categories)."""
    tr = report["tracking"]
    vs = tr["student_vs_teacher"]["all"]
    return {
        "success_ratio": vs["success_ratio"],
        "mpjpe_ratio": vs["mpjpe_ratio"],
        "meets_goal": vs["meets_goal"],
        "success_rate": tr["student"]["all"]["success_rate"],
        "mpjpe_m": tr["student"]["all"]["mpjpe_m"],
        "teacher_success_rate": tr["teacher"]["all"]["success_rate"],
        "iteration": report.get("iteration"),
        "prior_accuracy": report.get("prior_accuracy"),
    }


def stage3_figures(report: dict) -> dict:
    """The manifest's summary of a Stage-III eval JSON (the paper's Succ/Dist/Coll/Fail)."""
    s = report["summary"]
    return {
        "success_rate": s["succ_pct"] / 100.0,
        "dist_m": s["dist_m"],
        "coll": s.get("coll"),
        "fail_pct": s["fail_pct"],
        "episodes": s["episodes"],
        "split": report.get("split"),
        "protocol": report.get("protocol"),
    }


def stage2_at_goal(ev: dict | None) -> bool:
    return (
        bool(ev)
        and (ev.get("success_ratio") or 0.0) >= STAGE2_GOAL["success_ratio"] - 1e-9
        and (ev.get("mpjpe_ratio") or float("inf")) <= STAGE2_GOAL["mpjpe_ratio"] + 1e-9
    )


class PartsStep(Stage1Step):
    """A Stage-II or Stage-III step: as ``Stage1Step``, but its compact state travels as parts (module doc)."""

    def __init__(self, cfg: RunnerConfig, step: Step, manifest: Manifest):
        super().__init__(cfg, step, manifest)
        self.kind = kind_of(step.stage, step.name)
        self.stem = state_stem(step.stage, step.name)
        self.run_dir = cfg.work / "runs" / f"stage{step.stage}_{step.name}"
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.state_path = cfg.work / self.stem
        self.parts_dir = cfg.work / f"parts_{self.stem}"
        self.record_path = cfg.work / f"record_{self.stem}.json"
        self.index: Path | None = None  # of the packed state
        self.dropped = ["optimizer moments"]

    def prior(self) -> Path:
        """Stage III: the committed Stage-II state joined into the work dir (verified), its ``prior_checkpoint``."""
        rec = self.manifest.get(2, "stage2") or {}
        index = self.cfg.repo / rec.get("files", {}).get("policy", f"{committed_dir(2, 'stage2')}/missing")
        return materialise(index, self.cfg.work / "stage2_prior.pt", KINDS[2])

    def resume(self) -> Path | None:
        """This host's newest ``model_<it>.pt`` if at least as new as the committed state, else the committed
        state joined from its parts (``materialise``), else ``None``."""
        rec = self.manifest.get(self.step.stage, self.step.name) or {}
        index = rec.get("files", {}).get("policy")
        local = newest_model(self.run_dir)
        if local is not None and (not index or checkpoint_iteration(local, self.kind) >= rec.get("iterations", 0)):
            return local
        if not index:
            return None
        return materialise(self.cfg.repo / index, self.cfg.work / f"committed_{self.stem}", self.kind)

    def command(self, resume: Path | None) -> list[str]:
        c, s = self.cfg, self.step
        if s.stage == 2:
            args = [f"experts={c.checkpoints}", f"corpus={c.corpus}"]
        else:
            args = [f"task={s.name}", f"prior_checkpoint={self.prior_path}"]
        return train_command(c, self.run_dir, str(s.stage), *args, resume=resume)

    def out_room(self) -> tuple[int, int]:
        """(files, bytes) ``out`` has left for this step's parts, beside everything else there and its archive."""
        mine = (archive_name(self.step.stage, self.step.name).removesuffix("tar.gz"),)
        others = {
            p.name: p.stat().st_size
            for p in self.cfg.out.iterdir()
            if p.is_file() and not p.name.startswith(".") and not p.name.startswith(mine)
        }
        names = set(others) | {MANIFEST_FILE, "pipeline.log"}
        return MAX_OUT_FILES - len(names) - 1, MAX_OUT_TOTAL - sum(others.values()) - ARCHIVE_ROOM

    def split_state(self, model: Path) -> bool:
        """Compact ``model``, split it into ``out`` (bfloat16 weights when float32 parts would not fit); False when
        even that does not fit (nothing written)."""
        self.compact(model)
        files, room = self.out_room()

        def fits() -> bool:
            size = self.state_path.stat().st_size
            return math.ceil(size / parts.PART_BYTES) <= files and size <= room

        dropped = ["optimizer moments"]
        if not fits():
            to_bf16_state(self.state_path, self.kind)
            dropped.append("float32 weights (stored in bfloat16; normaliser statistics float32)")
        if not fits():
            say(
                self.cfg,
                f"{self.step.key}: the compact state ({self.state_path.stat().st_size / 2**20:.1f} MB in "
                f"bfloat16) does not fit {files} files / {room / 2**20:.0f} MB of out; not packed",
            )
            return False
        shutil.rmtree(self.parts_dir, ignore_errors=True)
        self.index = parts.split(self.state_path, self.parts_dir, part_bytes=parts.PART_BYTES)
        names = {p.name for p in parts.parts_of(self.index)}
        for p in parts.parts_of(self.index):
            atomic_write_bytes(self.cfg.out / p.name, p.read_bytes())
        for p in self.cfg.out.glob(f"{self.stem}.part*"):
            if p.name not in names:
                p.unlink()
        self.dropped = dropped
        return True

    def compact(self, model: Path) -> Path:
        return compact_state(model, self.state_path, self.kind)

    def pack_state(self, model: Path) -> bool:
        """Split the newest state into ``out`` before the archive is packed (a kill between the parts and the
        archive leaves parts the archive's index does not name, refused by unpack: the previous collect stands)."""
        return self.split_state(model)

    def state_members(self) -> dict[str, Path]:
        return {INDEX_MEMBER: self.index}

    def run(self, train_s: float) -> None:
        self.prior_path = self.prior() if self.step.stage == 3 else None
        super().run(train_s)

    def eval_command(self, model: Path) -> list[str]:
        c, s = self.cfg, self.step
        cmd = [
            c.python,
            str(c.repo / "scripts" / "eval.py"),
            f"stage={s.stage}",
            f"checkpoint={model}",
            f"device={c.device}",
            f"output={self.eval_path}",
        ]
        return cmd + ([f"task={s.name}"] if s.stage == 3 else [])

    def figures(self, report: dict) -> dict:
        return stage2_figures(report) if self.step.stage == 2 else stage3_figures(report)

    def describe(self, f: dict) -> str:
        if self.step.stage == 2:
            return f"student/teacher success {f['success_ratio']}, MPJPE ratio {f['mpjpe_ratio']}"
        return f"success {f['success_rate']:.1%}, dist {f['dist_m']:.2f} m, fail {f['fail_pct']:.1f}%"

    def at_goal(self, ev: dict | None) -> bool:
        return stage2_at_goal(ev) if self.step.stage == 2 else stage3_at_goal(self.step.name, ev)


class BaselineStep(PartsStep):
    """A baseline (``plan.BASELINES``): trained from scratch for exactly ``step.budget_s`` seconds (no resume),
    snapshotted as parts like a Stage-II/III step, evaluated by ``scripts/eval.py task=T checkpoint=…`` on each of
    its tasks (the Stage-III evaluator; the report is what ``scripts/tables.py`` reads)."""

    def __init__(self, cfg: RunnerConfig, step: Step, manifest: Manifest):
        super().__init__(cfg, step, manifest)
        self.spec = BASELINES[step.name]
        stamp = datetime.datetime.now().strftime("%Y%m%d_%H%M%S")
        self.run_dir = cfg.work / "runs" / f"baseline_{step.name}_{stamp}_{os.getpid()}"  # every run a fresh one
        self.eval_paths = {t: cfg.work / f"eval_{step.name}_{t}.json" for t in self.spec.tasks}
        self.dropped = ["optimizer moments"]

    def resume(self) -> Path | None:
        return None  # the baselines have no resume= (docs/baselines.md): every run starts from scratch

    def compact(self, model: Path) -> Path:
        return compact_weights(model, self.state_path, self.kind)

    def command(self, resume: Path | None) -> list[str]:
        c, spec = self.cfg, self.spec
        method = [f"task={spec.tasks[0]}"] if spec.method == "tokenhsi" else [f"experts={c.checkpoints}"]
        return train_command(c, self.run_dir, "baseline", f"method={spec.method}", f"corpus={c.corpus}", *method)

    def eval_command(self, model: Path, task: str) -> list[str]:  # type: ignore[override]
        c = self.cfg
        return [
            c.python,
            str(c.repo / "scripts" / "eval.py"),
            f"task={task}",
            f"checkpoint={model}",
            f"device={c.device}",
            f"output={self.eval_paths[task]}",
            *c.eval_args,
        ]

    def evaluate(self) -> dict | None:
        """``{task: report}`` of the tasks whose evaluation wrote a report (each within ``eval_reserve_s``)."""
        c, key = self.cfg, self.step.key
        model = self.eval_model()
        if model is None:
            say(c, f"{key}: no checkpoint written; nothing to evaluate")
            return None
        got = {}
        for task in self.spec.tasks:
            path = self.eval_paths[task]
            report = self.eval_report(self.eval_command(model, task), path, f"evaluation on {task}")
            if report is None:
                continue
            path.write_text(json.dumps(report, indent=1))  # what unpack installs and the tables read
            say(c, f"{key}: eval on {task}: {self.describe(stage3_figures(report))} ({report['_eval_seconds']:.0f} s)")
            got[task] = report
        return got or None

    def eval_members(self, report: dict) -> dict[str, Path]:
        return {f"eval_{t}.json": self.eval_paths[t] for t in report}

    def record(
        self,
        t0: float,
        it0: int,
        cmd: list[str],
        report: dict | None,
        partial: bool,
        train_seconds: float | None = None,
    ) -> dict:
        """The baseline's manifest record: files (parts index, ``eval_<task>``), ``eval`` per task (or None: a new
        run's checkpoint has no evaluation until it ends), ``budget``, ``at_goal`` = budget spent and evaluated."""
        name, spec = self.step.name, self.spec
        it = checkpoint_iteration(self.packed_model, self.kind)
        rec = self.manifest.entry(BASELINE, name)
        if rec["runs"] and rec["runs"][-1].get("partial"):
            rec["gpu_seconds"] = round(rec["gpu_seconds"] - rec["runs"][-1]["gpu_seconds"], 1)
            rec["runs"].pop()
        eval_s = sum(r.get("_eval_seconds", 0) for r in (report or {}).values())
        self.manifest.record_run(
            BASELINE, name, self.run_entry(t0, it0, cmd, eval_s, partial, train_seconds, it), iterations=it
        )
        base = committed_dir(BASELINE, name)
        rec["files"] = {"policy": f"{base}/{parts.index_name(self.stem)}"}
        rec["state_dropped"] = list(self.dropped)
        rec["method"], rec["tasks"] = spec.method, list(spec.tasks)
        rec["budget"] = {
            "train_seconds": self.step.budget_s,
            "from": Manifest.key(*spec.budget_from),
            "rule": "CHIP's training seconds of that record, trained from scratch in one run",
        }
        rec["eval"] = None  # a fresh run: the previous run's evaluation does not describe this checkpoint
        if report:
            rec["eval"] = {}
            for task, r in report.items():
                rec["eval"][task] = {
                    **stage3_figures(r),
                    "seed": r.get("seed"),
                    "command": r["_command"].replace(str(self.eval_model()), rec["files"]["policy"]),
                }
                rec["files"][f"eval_{task}"] = f"{base}/eval_{task}.json"
        spent, _ = baseline_status(rec, self.step.budget_s)
        rec["at_goal"] = bool(spent and rec["eval"] and set(rec["eval"]) == set(spec.tasks))
        return rec

    def describe(self, f: dict) -> str:
        return f"success {f['success_rate']:.1%}, dist {f['dist_m']:.2f} m, fail {f['fail_pct']:.1f}%"

    def at_goal(self, ev: dict | None) -> bool:
        return bool((self.manifest.get(BASELINE, self.step.name) or {}).get("at_goal"))


def run_baseline(cfg: RunnerConfig, step: Step, manifest: Manifest, left: float) -> None:
    """Run a baseline step if this invocation can give it its whole budget in one run (no resume); else say why."""
    evals = len(BASELINES[step.name].tasks)
    avail = left - (evals - 1) * cfg.eval_reserve_s  # one evaluation is already reserved in ``left``
    avail = min(avail, cfg.max_step_s) if cfg.max_step_s > 0 else avail
    if avail < step.budget_s:
        need = step.budget_s + evals * cfg.eval_reserve_s + 15.0
        say(
            cfg,
            f"{step.key}: not started: it must train {step.budget_s:.0f} s in one run (the baselines have no "
            f"resume=) and only {avail:.0f} s are left; an invocation with {need:.0f} s left runs it",
        )
        return
    try:
        BaselineStep(cfg, step, manifest).run(step.budget_s)
    except (parts.PartsError, CheckpointError) as e:
        say(cfg, f"{step.key}: not run: {e}")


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
            say(
                cfg,
                f"budget spent ({left:.0f} s of training time left < {cfg.min_step_s:.0f}); next: {steps[0].key}"
                f" ({steps[0].why})",
            )
            break
        step = steps[0]
        used = {p.name for p in cfg.out.iterdir() if p.is_file() and not p.name.startswith(".")} | {"pipeline.log"}
        if len(used) + 1 > MAX_OUT_FILES:  # MANIFEST.json + pipeline.log + an archive (and parts) per step
            say(cfg, f"out would exceed {MAX_OUT_FILES} files; next: {step.key}")
            break
        if step.stage == BASELINE:
            run_baseline(cfg, step, manifest, left)
            done.add(step.key)
            continue
        if step.stage != 1:
            try:
                PartsStep(cfg, step, manifest).run(min(left, cfg.max_step_s) if cfg.max_step_s > 0 else left)
            except (parts.PartsError, CheckpointError) as e:
                say(cfg, f"{step.key}: not run: {e}")
            done.add(step.key)
            continue
        runner = Stage1Step(cfg, step, manifest)
        committed = (manifest.get(1, step.name) or {}).get("files", {}).get("policy")
        if committed and resume_source(cfg, step, runner.run_dir) is None and step.key not in cfg.restart:
            say(
                cfg,
                f"{step.key}: the committed policy has no resumable state, and a fresh run would replace it "
                f"with a policy trained from scratch; skipped (RESTART={step.key} starts over)",
            )
            done.add(step.key)
            continue
        runner.run(min(left, cfg.max_step_s) if cfg.max_step_s > 0 else left)
        done.add(step.key)
    (cfg.out / "pipeline.log").write_text("\n".join(cfg.log) + "\n")
    for p in cfg.out.iterdir():
        if p.is_file() and p.stat().st_size > MAX_OUT_BYTES:
            say(cfg, f"warning: {p.name} is {p.stat().st_size / 2**20:.1f} MB > 16 MB and will not come back")
    return manifest
