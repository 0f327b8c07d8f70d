"""One GPU hold = one detached set of runners that trains until the hold's deadline (issue 28).

A hold is up to ``HOLD_S`` (1800) seconds of one machine, reached through calls of at most ten minutes. The
first call that can start training calls :func:`start`: it launches one pipeline runner per expert
(``scripts/gpu/pipeline.py run`` with ``ONLY=stage1/<expert>``), each in a new process session with SIGINT and
SIGTERM at their default action (a call's shell may have started us with SIGINT ignored), so they keep
training after the call returns and several experts share the GPU. Every later call only runs
:func:`collect`: wait up to N seconds (or until every runner has finished), then copy the newest snapshot of
each runner into the call's output folder, one tar per runner (``hold_<name>.tar``: its ``MANIFEST.json``,
its archive, its log; a Stage-II/III or baseline runner's state parts as separate files beside it) plus
``hold.log``. A runner trains an expert, or (``experts`` naming ``stage2``, a Stage-III task or a baseline of
``chip.pipeline.plan.BASELINES``: ``tokenhsi-navigation``, ``maskedmimic``, …) Stage II, that task or that
baseline; ``runner_name`` turns a plan key (``baseline/maskedmimic``) into a runner's name.
``unpack_hold`` validates such a folder and applies it to ``checkpoints/`` in one transaction
(``chip.pipeline.results``).

Files under ``hold_dir`` (default ``/tmp/chip_hold``): ``hold.json`` (start, deadline, runners and their
pids), ``out/<expert>/`` (each runner's ``$OUT``), ``work/`` (their shared ``$WORK``), ``runner_<expert>.log``.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

HOLD_FILE = "hold.json"
T0_FILE = "t0"  # written by the hold's first call (``date +%s``): the deadline counts from it
MAX_FILES = 8  # what one device call brings back
MAX_FILE_BYTES = 16 * 2**20
MAX_TOTAL_BYTES = 64 * 2**20
HOLD_LOGS = ("runner.log", "pipeline.log")  # a hold tar's logs besides MANIFEST.json and the archive


@dataclass
class HoldConfig:
    repo: Path
    hold_dir: Path
    experts: tuple[str, ...]
    hold_s: float = 1800.0  # the machine's longest hold, from the first call
    end_margin_s: float = 150.0  # kept free at the end for the last collect call and the return of its files
    env: dict[str, str] | None = None  # extra environment for the runners (CORPUS, RESTART, EVAL_RESERVE_S, ...)
    stagger_s: float = 3.0  # between runner starts (their first MJWarp compiles share one kernel cache)
    min_budget_s: float = 120.0  # a runner with less time than this before the deadline is not started
    corpus: Path | None = None  # the host's corpus, checked against ``corpus_hash`` before anything starts
    corpus_hash: str = ""  # ``chip.motion.fingerprint`` of the corpus the hold must train on ("" = not checked)
    python: str = sys.executable


PART_FILE = re.compile(r"(stage[23]|baseline)_.+\.state\.pt\.part\d{3}")  # a Stage-II/III or baseline state's part


def step_key(runner: str) -> str:
    """The plan key a runner named ``runner`` trains: an expert, ``stage2``, a Stage-III task or a baseline."""
    from chip.pipeline.plan import BASELINES, STAGE3_TASKS

    return (
        "stage2/stage2"
        if runner == "stage2"
        else f"stage3/{runner}"
        if runner in STAGE3_TASKS
        else f"baseline/{runner}"
        if runner in BASELINES
        else f"stage1/{runner}"
    )


def runner_name(key: str) -> str:
    """A runner's name from a plan key or a name: ``baseline/tokenhsi-navigation`` → ``tokenhsi-navigation``,
    ``stage3/navigation`` → ``navigation``, ``stage2/stage2`` → ``stage2``, ``stage1/hsi`` → ``hsi``; a name as is.
    ``ValueError`` for anything that is not a step of the plan."""
    from chip.motion.categories import EXPERTS
    from chip.pipeline.plan import BASELINES, STAGE3_TASKS

    name = key.split("/", 1)[1] if "/" in key else key
    if name not in (*EXPERTS, "stage2", *STAGE3_TASKS, *BASELINES) or ("/" in key and step_key(name) != key):
        raise ValueError(
            f"{key!r} is not a step: expected stage1/<expert>, stage2, stage3/<task> or baseline/<name> "
            f"with <name> one of {list(BASELINES)}"
        )
    return name


def part_prefix(runner: str) -> str | None:
    """The file-name prefix of a runner's state parts (None: a Stage-I runner has none)."""
    from chip.pipeline.state import archive_name

    key = step_key(runner)
    stage, name = key.split("/")
    if stage == "stage1":
        return None
    return archive_name(stage if stage == "baseline" else int(stage[-1]), name).removesuffix("tar.gz")


def _default_signals() -> None:
    """In the child before exec: SIGINT/SIGTERM back to their default (a background start inherits SIGINT ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def hold_start_time(hold_dir: Path) -> float:
    """The hold's first call (``hold_dir/t0``), else now."""
    try:
        return float((hold_dir / T0_FILE).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return time.time()


class CorpusMismatch(RuntimeError):
    """The host's corpus is not the one the hold was given (one line: which folder, which hashes)."""


def check_corpus(corpus: Path, expected: str) -> str:
    """The host corpus's content hash; raises ``CorpusMismatch`` if it differs from ``expected`` (when given) or
    from the hash its own ``stats.json`` records (a corpus gathered from parts that do not fit together)."""
    from chip.motion.fingerprint import corpus_fingerprint, recorded_fingerprint

    got = corpus_fingerprint(corpus)
    if expected and got != expected:
        raise CorpusMismatch(f"{corpus}: content hash {got} is not the expected {expected}; nothing started")
    recorded = recorded_fingerprint(corpus)
    if recorded and got != recorded:
        raise CorpusMismatch(
            f"{corpus}: content hash {got} differs from its stats.json content_hash {recorded}; nothing started"
        )
    return got


def start(cfg: HoldConfig) -> dict:
    """Launch one detached runner per expert; returns (and writes) ``hold.json``. Refuses a second start."""
    cfg.hold_dir.mkdir(parents=True, exist_ok=True)
    hold_path = cfg.hold_dir / HOLD_FILE
    if hold_path.is_file():
        raise RuntimeError(
            f"{hold_path} exists: this host's hold has started already (training is never "
            "restarted within a hold; use collect)"
        )
    if not cfg.experts:
        raise ValueError("no experts to train in this hold")
    corpus_hash = check_corpus(cfg.corpus, cfg.corpus_hash) if cfg.corpus is not None else None
    t0 = hold_start_time(cfg.hold_dir)
    deadline = t0 + cfg.hold_s - cfg.end_margin_s
    runners = {}
    for i, e in enumerate(cfg.experts):
        if i:
            time.sleep(cfg.stagger_s)
        out = cfg.hold_dir / "out" / e
        out.mkdir(parents=True, exist_ok=True)
        budget = deadline - time.time()
        if budget < cfg.min_budget_s:
            raise RuntimeError(f"only {budget:.0f} s left before the hold's deadline: nothing started for {e}")
        env = dict(os.environ, **(cfg.env or {}))
        env.update(ONLY=step_key(e), OUT=str(out), WORK=str(cfg.hold_dir / "work"), BUDGET_S=f"{budget:.0f}")
        log = open(cfg.hold_dir / f"runner_{e}.log", "ab")
        proc = subprocess.Popen(
            [cfg.python, str(cfg.repo / "scripts" / "gpu" / "pipeline.py"), "run"],
            cwd=cfg.repo,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=_default_signals,
        )
        log.close()
        runners[e] = {"pid": proc.pid, "out": str(out), "budget_s": round(budget)}
    info = {
        "t0": t0,
        "started": time.time(),
        "deadline": deadline,
        "hold_s": cfg.hold_s,
        "corpus_hash": corpus_hash,
        "runners": runners,
    }
    hold_path.write_text(json.dumps(info, indent=1) + "\n")
    return info


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a finished child of this process is a zombie until reaped: not alive
        done, _ = os.waitpid(pid, os.WNOHANG)
        return done == 0
    except ChildProcessError:
        pass
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return True


def running(hold_dir: Path) -> list[str]:
    info = json.loads((hold_dir / HOLD_FILE).read_text())
    return [e for e, r in info["runners"].items() if _alive(r["pid"])]


_PROGRESS = {
    "iteration": re.compile(r"Learning iteration (\d+)/"),
    "steps_per_s": re.compile(r"Steps per second:\s+(\d+)"),
    "episode_length": re.compile(r"Mean episode length:\s+([\d.]+)"),
}


def train_progress(log: Path, tail_bytes: int = 65536) -> dict[str, float]:
    """The newest iteration, env steps/s and mean episode length an rsl-rl training log printed."""
    try:
        with open(log, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - tail_bytes))
            text = f.read().decode(errors="replace")
    except OSError:
        return {}
    got = {}
    for key, rx in _PROGRESS.items():
        found = rx.findall(text)
        if found:
            got[key] = float(found[-1])
    return got


def collect(hold_dir: Path, out: Path, wait_s: float, poll_s: float = 2.0, names: tuple[str, ...] = ()) -> list[str]:
    """Wait up to ``wait_s`` (less once every runner has finished), then pack the newest snapshots into ``out``.

    Returns the lines written to ``out/hold.log``. At most ``MAX_FILES`` files, each ≤ 16 MB, ≤ 64 MB together;
    a Stage-II/III runner's parts travel as separate files beside its tar, and a runner whose tar and parts do
    not fit together is left out whole and named in the log (``names``: collect only these runners, so a later
    call brings it).
    """
    hold_path = hold_dir / HOLD_FILE
    if not hold_path.is_file():
        raise FileNotFoundError(f"{hold_path} missing: no hold was started on this host (run start first)")
    info = json.loads(hold_path.read_text())
    end = time.time() + wait_s
    while time.time() < end and running(hold_dir):
        time.sleep(min(poll_s, max(0.0, end - time.time())))
    out.mkdir(parents=True, exist_ok=True)
    alive = set(running(hold_dir))
    now = time.time()
    lines = [
        f"hold: {now - info['t0']:.0f} s since the first call, deadline in {info['deadline'] - now:.0f} s; "
        f"running: {', '.join(sorted(alive)) or 'none'}"
    ]
    total, total_sps = 0, 0.0
    used = 1  # hold.log
    for e, r in info["runners"].items():
        if names and e not in names:
            continue
        src = Path(r["out"])
        found = sorted(src.iterdir()) if src.is_dir() else []
        files = [p for p in found if p.is_file() and not p.name.startswith(".")]  # not a write's temp file
        part_files = [p for p in files if PART_FILE.fullmatch(p.name)]
        members = [p for p in files if p not in part_files]
        if not any(p.name.endswith(".tar.gz") for p in members):
            lines.append(f"{e}: no snapshot yet" + ("" if e in alive else " and its runner has ended"))
        if not members:
            continue
        part_bytes = sum(p.stat().st_size for p in part_files)
        if used + 1 + len(part_files) > MAX_FILES:
            lines.append(
                f"{e}: not packed, its tar and {len(part_files)} parts do not fit the {MAX_FILES} files a "
                f"call brings back; a later collect with NAMES={e} brings it"
            )
            continue
        target = out / f"hold_{e}.tar"
        with tempfile.NamedTemporaryFile(dir=out, delete=False, suffix=".tmp") as tmp:
            with tarfile.open(fileobj=tmp, mode="w") as tar:
                for p in members:
                    tar.add(p, arcname=p.name)
                runner_log = hold_dir / f"runner_{e}.log"
                if runner_log.is_file():
                    tar.add(runner_log, arcname="runner.log")
        size = Path(tmp.name).stat().st_size
        big = [p.name for p in part_files if p.stat().st_size > MAX_FILE_BYTES]
        if size > MAX_FILE_BYTES or big or total + size + part_bytes > MAX_TOTAL_BYTES:
            os.unlink(tmp.name)
            lines.append(
                f"{e}: snapshot of {(size + part_bytes) / 2**20:.1f} MB ({len(part_files)} parts) does not "
                f"fit what a call brings back; not packed (a later collect with NAMES={e} brings it)"
            )
            continue
        for p in part_files:  # the parts first: a tar in out always has its parts beside it
            data = p.read_bytes()
            with tempfile.NamedTemporaryFile(dir=out, delete=False, suffix=".tmp") as ptmp:
                ptmp.write(data)
            os.replace(ptmp.name, out / p.name)
        os.replace(tmp.name, target)
        total += size + part_bytes
        used += 1 + len(part_files)
        newest = max((p.stat().st_mtime for p in members), default=now)
        prog = train_progress(hold_dir / "work" / f"train_{e}.log")
        total_sps += prog.get("steps_per_s", 0.0) if e in alive else 0.0
        lines.append(
            f"{e}: {'running' if e in alive else 'finished'}, snapshot {now - newest:.0f} s old, "
            f"{(size + part_bytes) / 2**20:.1f} MB"
            + (f" with {len(part_files)} parts" if part_files else "")
            + "; "
            + ", ".join(f"{k} {v:g}" for k, v in prog.items())
        )
    if total_sps:
        lines.append(f"env steps/s of the running experts together: {total_sps:.0f}")
    try:
        smi = subprocess.run(
            ["nvidia-smi", "--query-gpu=name,memory.used,memory.total,utilization.gpu", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        if smi:
            lines.append(f"gpu: {smi}")
    except (OSError, subprocess.TimeoutExpired):
        pass
    (out / "hold.log").write_text("\n".join(lines) + "\n")
    return lines


def unpack_hold(folder: Path, repo: Path) -> list[str]:
    """Bring every ``hold_<expert>.tar`` of a collect into ``repo/checkpoints``: all tars validated, then applied in
    one transaction (``chip.pipeline.results``); each tar's runner and pipeline logs go to ``runs/pipeline``."""
    from chip.motion.categories import EXPERTS
    from chip.pipeline.plan import BASELINES, STAGE3_TASKS
    from chip.pipeline.results import ResultError, apply_results, extract_flat, open_regular

    def allowed(member: str) -> bool:  # the archives' names are checked by apply_results
        return member in ("MANIFEST.json", *HOLD_LOGS) or (
            member.startswith(("stage", "baseline")) and member.endswith(".tar.gz")
        )

    tars = sorted(folder.glob("hold_*.tar"))
    if not tars:
        raise ResultError(f"{folder}: no hold_<expert>.tar (not the output of a hold's collect)")
    lines, folders, logs = [], [], []
    with tempfile.TemporaryDirectory(prefix="chip_hold_") as d:
        for t in tars:
            name = t.name[len("hold_") : -len(".tar")]
            if name not in (*EXPERTS, "stage2", *STAGE3_TASKS, *BASELINES):
                raise ResultError(
                    f"{t}: tar name: expected hold_<name>.tar with <name> one of {sorted(EXPERTS)}, "
                    f"stage2, one of {list(STAGE3_TASKS)} or one of {list(BASELINES)}"
                )
            got = extract_flat(t, Path(d) / name, allowed, gz=False)
            if "MANIFEST.json" not in got:
                lines.append(f"{name}: no MANIFEST.json in {t.name}; skipped")
                continue
            prefix = part_prefix(name)
            for p in sorted(folder.iterdir()) if prefix else []:  # its parts lie beside the tars; checked by apply
                if PART_FILE.fullmatch(p.name) and p.name.startswith(prefix):
                    with open_regular(p, MAX_FILE_BYTES) as f:
                        (Path(d) / name / p.name).write_bytes(f.read())
            folders.append(Path(d) / name)
            logs.append(repo / "runs" / "pipeline" / f"hold_{name}")
        lines += apply_results(folders, repo, logs) if folders else []
        for f, log_dir in zip(folders, logs, strict=True):
            for extra in HOLD_LOGS:
                if (f / extra).is_file():
                    log_dir.mkdir(parents=True, exist_ok=True)
                    (log_dir / extra).write_bytes((f / extra).read_bytes())
    return lines
