"""Validate results that come back from another machine and apply them to ``checkpoints/``, all or nothing.

A results folder is a pipeline runner's ``$OUT``: ``MANIFEST.json`` plus one ``stage1_<expert>.tar.gz`` per
step (``chip.pipeline.runner``), and for Stage II / a Stage-III task ``stage2_stage2.tar.gz`` /
``stage3_<task>.tar.gz`` (record, eval, logs, the parts index ``state.pt.parts.json``) with the flat parts
``stage<k>_<name>.state.pt.partNNN`` beside it: every part verified (``parts.verify``), the joined state loaded as
its kind at the record's iteration; installed as ``checkpoints/stage2/`` and ``checkpoints/stage3/<task>/``
(index, parts, ``eval.json``). Nothing in it is trusted. Every folder of a call is checked whole before
``checkpoints/`` is touched: archive names, regular files only, flat members of known names and bounded sizes,
the record (``record.json``, else the folder manifest's), every checkpoint loaded as its kind, and no step
backwards from the committed record. A refusal is one line (``ResultError``) naming the archive and the field.

Then one transaction: each expert's new folder is staged as ``checkpoints/.<expert>.incoming-<pid>``, a journal
``checkpoints/.unpack-<pid>.json`` is written, the old folders are renamed aside (``.<expert>.old-<pid>``) and
the staged ones in, and the manifest is written last. An exception restores every swapped folder; a killed
unpack is rolled back (or, if its manifest was written, finished) by the next one. Logs and TensorBoard events
go to ``logs_dir/<archive stem>`` (default ``repo/runs/pipeline``) after the commit (not transactional).

Baselines (issue 31 §5): ``baseline_<name>.tar.gz`` (``name`` in ``chip.pipeline.plan.BASELINES``) with its parts,
checked like a Stage-II/III archive (the joined weights loaded as the method's kind, ``chip.baselines.KINDS``) plus
one ``eval_<task>.json`` per evaluated task (a Stage-III report of that task, split and method); installed as
``checkpoints/baseline/<name>/``. A baseline whose budget is spent (``at_goal``) also has its reports written
where ``scripts/tables.py`` reads them, ``docs/results/tables/<method>_<task>_s<seed>.json``, after the commit.
A fresh baseline run may have fewer iterations than the committed one (no resume); it must still extend the
committed runs.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import stat
import sys
import tarfile
import tempfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from chip.motion.categories import EXPERTS
from chip.pipeline import parts
from chip.pipeline.manifest import MANIFEST_FILE, Manifest, ManifestError
from chip.pipeline.plan import BASELINE, BASELINES, STAGE3_TASKS
from chip.pipeline.runner import INDEX_MEMBER, RECORD_FILE, STAGE1_KIND, committed_dir, kind_of, state_stem
from chip.utils.checkpoint import CheckpointError, WriteFailed, atomic_write_text, load_checkpoint, pid_alive

MAX_MEMBER_BYTES = 64 * 2**20  # one member of an archive (a policy is ~1 MB, a compact state ~4 MB)
MAX_ARCHIVE_BYTES = 256 * 2**20  # one archive: its file and its members together
MAX_MEMBERS = 64
INSTALLED = {"policy": "policy.pt", "state": "state.pt", "eval": "eval.json"}  # record "files" key -> member
LOG_MEMBERS = (RECORD_FILE, "train.log", "config_history.yaml")
TB_MEMBER = re.compile(r"tb_events\.out\.tfevents\.[A-Za-z0-9._-]+")
ARCHIVE = re.compile(r"(stage[123]|baseline)_(.*)\.tar\.gz")
NAMES = {1: tuple(EXPERTS), 2: ("stage2",), 3: STAGE3_TASKS, BASELINE: tuple(BASELINES)}
REPORT_NUMBERS = ("episodes", "succ_pct", "dist_m", "fail_pct")  # of a Stage-III report's summary


def parse_archive(name: str) -> tuple[int | str, str] | None:
    """(stage, name) of a known archive name (``stage1_hsi.tar.gz``, ``baseline_maskedmimic.tar.gz``), else None."""
    m = ARCHIVE.fullmatch(name)
    if m is None:
        return None
    stage = BASELINE if m.group(1) == BASELINE else int(m.group(1)[-1])
    return (stage, m.group(2)) if m.group(2) in NAMES[stage] else None


def table_run_id(name: str, task: str) -> str:
    """The ``chip.baselines.tables`` run a baseline's report of ``task`` fills: ``tokenhsi_navigation`` …"""
    return f"{BASELINES[name].method}_{task}"


MAX_PARTS = 16
PART_NAME = re.compile(r"\.part\d{3}$")


class ResultError(ValueError):
    """Results from another machine refused: one line naming the archive (or folder) and the field."""


def _short(value: object, n: int = 80) -> str:
    r = repr(value)
    return r if len(r) <= n else r[: n - 3] + "..."


def stage_member_allowed(name: str) -> bool:
    return name in INSTALLED.values() or name in LOG_MEMBERS or bool(TB_MEMBER.fullmatch(name))


def parts_member_allowed(name: str) -> bool:
    """A Stage-II/III archive: its record, eval, logs and the parts index (the parts lie beside it)."""
    return name in (INDEX_MEMBER, "eval.json") or name in LOG_MEMBERS or bool(TB_MEMBER.fullmatch(name))


def baseline_member_allowed(name: str) -> Callable[[str], bool]:
    """A baseline archive: as a Stage-II/III archive, with ``eval_<task>.json`` per task instead of ``eval.json``."""
    evals = {f"eval_{t}.json" for t in BASELINES[name].tasks}
    return lambda m: m != "eval.json" and (m in evals or parts_member_allowed(m))


def dest_of(stage: int | str, name: str) -> str:
    """The folder of artefact (stage, name) relative to ``checkpoints/``: ``hsi``, ``stage2``, ``stage3/<task>``."""
    return name if stage == 1 else committed_dir(stage, name).removeprefix("checkpoints/")


def open_regular(path: Path, limit: int):
    """``path`` opened for reading if it is a regular file (not a link, FIFO or device) of at most ``limit``
    bytes; checked by ``lstat`` before opening and by ``fstat`` after (never blocks on a FIFO)."""
    try:
        st = os.lstat(path)
    except OSError as e:
        raise ResultError(f"{path}: not readable ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ResultError(f"{path}: not a regular file (a link, FIFO, device or folder); refused")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as e:
        raise ResultError(f"{path}: not readable ({e.strerror})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_size > limit:
        os.close(fd)
        why = "not a regular file" if not stat.S_ISREG(st.st_mode) else f"{st.st_size} bytes > the limit of {limit}"
        raise ResultError(f"{path}: {why}; refused")
    return os.fdopen(fd, "rb")


def extract_flat(archive: Path, dest: Path, allowed: Callable[[str], bool], gz: bool = True) -> dict[str, Path]:
    """Extract ``archive`` into ``dest``: only flat regular files with allowed, distinct names, each at most
    ``MAX_MEMBER_BYTES`` (the header's size checked before reading, the data streamed in chunks), at most
    ``MAX_ARCHIVE_BYTES`` together. Returns member name -> extracted path."""
    dest.mkdir(parents=True, exist_ok=True)
    got: dict[str, Path] = {}
    total = 0
    try:
        with open_regular(archive, MAX_ARCHIVE_BYTES) as f, tarfile.open(fileobj=f, mode="r|gz" if gz else "r|") as tar:
            for m in tar:
                if (
                    m.type not in (tarfile.REGTYPE, tarfile.AREGTYPE)
                    or "/" in m.name
                    or m.name.startswith(".")
                    or not m.name
                ):
                    raise ResultError(f"{archive}: member {_short(m.name)} is not a flat regular file; refused")
                if not allowed(m.name):
                    raise ResultError(f"{archive}: member {_short(m.name)} is not a known result file; refused")
                if m.name in got or len(got) >= MAX_MEMBERS:
                    raise ResultError(f"{archive}: member {m.name!r} repeated or more than {MAX_MEMBERS} members")
                total += m.size
                if m.size > MAX_MEMBER_BYTES or total > MAX_ARCHIVE_BYTES:
                    raise ResultError(
                        f"{archive}: member {m.name!r} declares {m.size} bytes; limits are "
                        f"{MAX_MEMBER_BYTES} a member, {MAX_ARCHIVE_BYTES} an archive"
                    )
                with open(dest / m.name, "wb") as out:  # in 1-MiB chunks; tarfile reads no more than m.size
                    shutil.copyfileobj(tar.extractfile(m), out, 1 << 20)
                got[m.name] = dest / m.name
    except (tarfile.TarError, EOFError, OSError, zlib.error) as e:
        raise ResultError(f"{archive}: not a readable archive ({type(e).__name__}: {e})") from None
    return got


# ----------------------------------------------------------------------------------------------- validation
def check_record(rec: object, name: str, where: str, stage: int | str = 1) -> dict:
    """``rec`` if it is a well-formed record of (``stage``, ``name``); else ``ResultError`` naming the field."""

    def bad(key: str, expected: str) -> ResultError:
        return ResultError(f"{where}: record field {key!r}: expected {expected}, got {_short(rec.get(key))}")

    def number(v: object) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if not isinstance(rec, dict):
        raise ResultError(f"{where}: record: expected a JSON object, got {type(rec).__name__}")
    if type(rec.get("stage")) is not type(stage) or rec["stage"] != stage:
        raise bad("stage", repr(stage))
    if rec.get("name") != name:
        raise bad("name", repr(name))
    if type(rec.get("iterations")) is not int or rec["iterations"] < 0:
        raise bad("iterations", "an int >= 0")
    if not number(rec.get("gpu_seconds")) or not math.isfinite(rec["gpu_seconds"]) or rec["gpu_seconds"] < 0:
        raise bad("gpu_seconds", "a finite number >= 0")
    if not isinstance(rec.get("runs"), list) or not all(isinstance(r, dict) for r in rec["runs"]):
        raise bad("runs", "a list of objects")
    if not isinstance(rec.get("at_goal"), bool):
        raise bad("at_goal", "true or false")
    ev = rec.get("eval", "missing")
    need = ("success_rate", "mpjpe_m") if stage == 1 else ("success_rate",)
    if stage == BASELINE:
        tasks = BASELINES[name].tasks
        if ev is not None and not (
            isinstance(ev, dict)
            and ev
            and set(ev) <= set(tasks)
            and all(isinstance(v, dict) and all(number(v.get(k)) for k in need) for v in ev.values())
        ):
            raise bad("eval", f"null or an object {{task: {{success_rate: number, ...}}}} with tasks of {list(tasks)}")
        budget = rec.get("budget")
        if not (
            isinstance(budget, dict)
            and number(budget.get("train_seconds"))
            and math.isfinite(budget["train_seconds"])
            and budget["train_seconds"] >= 0
        ):
            raise bad("budget", "an object with a finite number 'train_seconds' >= 0")
    elif ev is not None and not (isinstance(ev, dict) and all(number(ev.get(k)) for k in need)):
        raise bad("eval", f"null or an object with numbers {need}")
    files = rec.get("files")
    if stage == 1:
        want = {k: f"checkpoints/{name}/{m}" for k, m in INSTALLED.items()}
    elif stage == BASELINE:
        base = committed_dir(stage, name)
        want = {
            "policy": f"{base}/{parts.index_name(state_stem(stage, name))}",
            **{f"eval_{t}": f"{base}/eval_{t}.json" for t in BASELINES[name].tasks},
        }
    else:
        base = committed_dir(stage, name)
        want = {"policy": f"{base}/{parts.index_name(state_stem(stage, name))}", "eval": f"{base}/eval.json"}
    if not isinstance(files, dict) or "policy" not in files or any(want.get(k) != v for k, v in files.items()):
        raise bad("files", f"'policy' and optionally {sorted(set(want) - {'policy'})} exactly as {want}")
    return rec


def _check_checkpoints(archive: Path, got: dict[str, Path], rec: dict) -> None:
    for key in rec["files"]:
        if INSTALLED[key] not in got:
            raise ResultError(f"{archive}: record field 'files' names {key!r} but the archive has no {INSTALLED[key]}")
    installed = {INSTALLED[k] for k in rec["files"]}
    for member in ("policy.pt", "state.pt"):
        if member in installed:
            try:
                ckpt = load_checkpoint(got[member], STAGE1_KIND)
            except CheckpointError as e:
                raise ResultError(f"{archive}: member {member}: " + str(e).replace(str(got[member]), member)) from None
            if member == "state.pt" and ckpt["iteration"] != rec["iterations"]:
                raise ResultError(
                    f"{archive}: member state.pt: iteration {ckpt['iteration']} is not the record's "
                    f"'iterations' {rec['iterations']}"
                )
    if "eval" in rec["files"]:
        try:
            ok = isinstance(json.loads(got["eval.json"].read_bytes()), dict)
        except (ValueError, UnicodeDecodeError):
            ok = False
        if not ok:
            raise ResultError(f"{archive}: member eval.json: expected a JSON object")


def _check_report(archive: Path, member: Path, name: str, task: str) -> None:
    """A baseline's ``eval_<task>.json``: a Stage-III report of ``task`` on split ``train`` by the baseline's method,
    with a seed and the summary numbers the tables read."""
    try:
        rep = json.loads(member.read_bytes())
    except (ValueError, UnicodeDecodeError):
        rep = None
    where = f"{archive}: member {member.name}"
    if not isinstance(rep, dict):
        raise ResultError(f"{where}: expected a JSON object")
    want = {"task": task, "split": "train", "method": BASELINES[name].method}
    for k, v in want.items():
        if rep.get(k) != v:
            raise ResultError(f"{where}: field {k!r}: expected {v!r}, got {_short(rep.get(k))}")
    if type(rep.get("seed")) is not int:
        raise ResultError(f"{where}: field 'seed': expected an int, got {_short(rep.get('seed'))}")
    s = rep.get("summary")
    if not isinstance(s, dict) or not all(
        isinstance(s.get(k), (int, float)) and not isinstance(s.get(k), bool) and math.isfinite(s[k])
        for k in REPORT_NUMBERS
    ):
        raise ResultError(f"{where}: field 'summary': expected finite numbers {list(REPORT_NUMBERS)}")


def _check_parts(archive: Path, got: dict[str, Path], rec: dict, stage: int | str, name: str, scratch: Path) -> dict:
    """A Stage-II/III archive: its index (a member) and every part it names (flat files beside the archive, copied
    into ``scratch``) verified by ``parts.verify``, the joined state loaded as its kind at the record's iteration.
    Returns installed file name -> extracted path (index, parts, eval.json)."""
    stem = state_stem(stage, name)
    if INDEX_MEMBER not in got:
        raise ResultError(f"{archive}: record field 'files' names 'policy' but the archive has no {INDEX_MEMBER}")
    index = scratch / parts.index_name(stem)
    shutil.copyfile(got[INDEX_MEMBER], index)
    try:
        idx = parts.read_index(index)
    except parts.PartsError as e:
        raise ResultError(f"{archive}: member {INDEX_MEMBER}: " + str(e).replace(f"{index}: ", "")) from None
    if idx["name"] != stem:
        raise ResultError(f"{archive}: member {INDEX_MEMBER}: field 'name' is {idx['name']!r}, expected {stem!r}")
    if not 1 <= len(idx["parts"]) <= MAX_PARTS:
        raise ResultError(
            f"{archive}: member {INDEX_MEMBER}: field 'parts': {len(idx['parts'])} parts, expected 1 to {MAX_PARTS}"
        )
    files = {index.name: index}
    n = len(idx["parts"])
    for i, rec_part in enumerate(idx["parts"]):
        pn = rec_part["name"]
        if not re.fullmatch(re.escape(stem) + r"\.part\d{3}", pn):
            raise ResultError(
                f"{archive}: member {INDEX_MEMBER}: field 'parts[{i}].name' is {pn!r}, not {stem}.partNNN"
            )
        src = archive.parent / pn
        if not os.path.lexists(src):
            raise ResultError(f"{src}: missing (part {i + 1} of {n} of {archive.name}); refused")
        with open_regular(src, MAX_MEMBER_BYTES) as f, open(scratch / pn, "wb") as out:
            shutil.copyfileobj(f, out, 1 << 20)
        files[pn] = scratch / pn
    try:
        joined = parts.join(index, scratch / f"{stem}.joined")
    except parts.PartsError as e:
        raise ResultError(f"{archive}: " + str(e).replace(str(scratch), str(archive.parent)) + "; refused") from None
    try:
        ckpt = load_checkpoint(joined, kind_of(stage, name))
    except CheckpointError as e:
        raise ResultError(f"{archive}: joined parts: " + str(e).replace(str(joined), stem)) from None
    finally:
        joined.unlink()
    if ckpt["iteration"] != rec["iterations"]:
        raise ResultError(
            f"{archive}: joined parts: iteration {ckpt['iteration']} is not the record's 'iterations' "
            f"{rec['iterations']}"
        )
    if "eval" in rec["files"]:
        if "eval.json" not in got:
            raise ResultError(f"{archive}: record field 'files' names 'eval' but the archive has no eval.json")
        _check_checkpoints(archive, got, {"files": {"eval": 1}})
        files["eval.json"] = got["eval.json"]
    for key in sorted(k for k in rec["files"] if k.startswith("eval_")):  # a baseline's reports, one per task
        member, task = f"{key}.json", key.removeprefix("eval_")
        if member not in got:
            raise ResultError(f"{archive}: record field 'files' names {key!r} but the archive has no {member}")
        if task not in (rec.get("eval") or {}):
            raise ResultError(f"{archive}: record field 'eval': no figures for {task!r}, whose report it carries")
        _check_report(archive, got[member], name, task)
        files[member] = got[member]
    return files


def _check_progress(archive: Path, rec: dict, old: dict | None) -> bool:
    """Whether ``rec`` is new (False: exactly the committed record); refuses a step backwards."""
    if old is None:
        return True
    if rec == old:
        return False
    if rec["iterations"] < old.get("iterations", 0) and rec["stage"] != BASELINE:  # a baseline run starts afresh
        raise ResultError(
            f"{archive}: record field 'iterations': {rec['iterations']} is behind the committed "
            f"{old.get('iterations')} (an older result); refused"
        )
    base = list(old.get("runs", []))
    if base and base[-1].get("partial"):
        base.pop()  # a partial run is replaced by the run that continues it
    if rec["runs"][: len(base)] != base:
        raise ResultError(
            f"{archive}: record field 'runs': does not extend the committed {len(base)} finished "
            "run(s) (an older or forged history); refused"
        )
    return True


@dataclass
class Accepted:
    """One archive that passed every check: its record and its extracted files (in a temporary folder)."""

    name: str
    archive: Path
    record: dict
    files: dict[str, Path]  # extracted member or installed name -> path
    logs: Path  # where its logs go
    new: bool = True  # False: the committed record already is this one
    stage: int | str = 1
    installed: dict[str, Path] | None = None  # Stage II/III: file name in its folder -> path (else ``INSTALLED``)

    @property
    def key(self) -> str:
        return Manifest.key(self.stage, self.name)

    @property
    def dest(self) -> str:
        return dest_of(self.stage, self.name)

    def to_install(self) -> dict[str, Path]:
        if self.installed is not None:
            return self.installed
        return {INSTALLED[k]: self.files[INSTALLED[k]] for k in self.record["files"]}


def validate_folder(folder: Path, committed: Manifest, scratch: Path, logs_dir: Path) -> list[Accepted]:
    """Check every archive of ``folder`` (extracted under ``scratch``); refuses the first problem (one line)."""
    if not folder.is_dir():
        raise ResultError(f"{folder}: not a folder")
    if not os.path.lexists(folder / MANIFEST_FILE):
        raise ResultError(f"{folder / MANIFEST_FILE} missing: not a pipeline output folder")
    with open_regular(folder / MANIFEST_FILE, MAX_MEMBER_BYTES):
        pass  # a regular file of a bounded size: now it may be parsed
    try:
        sent = Manifest.load(folder / MANIFEST_FILE)
    except ManifestError as e:
        raise ResultError(str(e)) from None
    archives = sorted(folder.glob("stage*.tar.gz"))
    archives = sorted([*archives, *folder.glob("baseline*.tar.gz")])
    for a in archives:
        if parse_archive(a.name) is None:
            raise ResultError(
                f"{a}: archive name: expected stage1_<expert>.tar.gz with <expert> one of "
                f"{sorted(EXPERTS)}, stage2_stage2.tar.gz, stage3_<task>.tar.gz with <task> one of "
                f"{list(STAGE3_TASKS)} or baseline_<name>.tar.gz with <name> one of "
                f"{list(BASELINES)}; refused"
            )
    accepted = []
    for a in archives:
        stage, name = parse_archive(a.name)
        where = scratch / a.name.removesuffix(".tar.gz")
        allowed = (
            stage_member_allowed
            if stage == 1
            else baseline_member_allowed(name)
            if stage == BASELINE
            else parts_member_allowed
        )
        got = extract_flat(a, where, allowed)
        if RECORD_FILE in got:
            try:
                rec = json.loads(got[RECORD_FILE].read_bytes())
            except (ValueError, UnicodeDecodeError) as e:
                raise ResultError(f"{a}: member {RECORD_FILE}: not readable JSON ({e})") from None
        else:
            rec = sent.get(stage, name)
            if rec is None:
                raise ResultError(f"{a}: no record stage{stage}/{name} in the archive or {folder / MANIFEST_FILE}")
        check_record(rec, name, str(a), stage)
        installed = None
        if stage == 1:
            _check_checkpoints(a, got, rec)
        else:
            (where / "installed").mkdir()
            installed = _check_parts(a, got, rec, stage, name, where / "installed")
        new = _check_progress(a, rec, committed.get(stage, name))
        accepted.append(Accepted(name, a, rec, got, logs_dir / a.name.removesuffix(".tar.gz"), new, stage, installed))
    return accepted


# ----------------------------------------------------------------------------------------------- transaction
def _journal(ckpt: Path, pid: int) -> Path:
    return ckpt / f".unpack-{pid}.json"


def _incoming(ckpt: Path, rel: str, pid: int) -> Path:
    """Beside ``ckpt/rel`` (``hsi``, ``stage2``, ``stage3/<task>``): its staged new folder."""
    return (ckpt / rel).parent / f".{Path(rel).name}.incoming-{pid}"


def _aside(ckpt: Path, rel: str, pid: int) -> Path:
    return (ckpt / rel).parent / f".{Path(rel).name}.old-{pid}"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif os.path.lexists(path):
        path.unlink()


def _roll_back(ckpt: Path, pid: int, had: dict[str, bool]) -> None:
    """Undo the swaps of transaction ``pid``: each expert's folder back to what it was before."""
    for name, existed in had.items():
        dest, aside, inc = ckpt / name, _aside(ckpt, name, pid), _incoming(ckpt, name, pid)
        if existed and os.path.lexists(aside):
            _remove(dest)
            os.rename(aside, dest)
        elif not existed and not os.path.lexists(inc):
            _remove(dest)  # swapped in where there was nothing
        _remove(inc)


def recover(ckpt: Path) -> list[str]:
    """Finish or undo an unpack killed mid-transaction (its journal left behind by a pid that is gone): finished
    if its manifest was written, else rolled back. Leftover staged folders of gone pids are removed."""
    notes = []
    for j in sorted(ckpt.glob(".unpack-*.json")):
        pid = int(j.stem.split("-")[1]) if j.stem.split("-")[1].isdigit() else -1
        if pid == os.getpid() or pid < 0:
            continue
        if pid_alive(pid):
            raise ResultError(
                f"{j}: another unpack (pid {pid}) is applying results; wait for it to end (or, if "
                "none runs, its pid was reused: delete this file)"
            )
        try:
            journal, now = json.loads(j.read_text()), Manifest.load(ckpt / MANIFEST_FILE)
        except (OSError, ValueError) as e:
            raise ResultError(f"{j}: the journal of a killed unpack is unreadable ({e}); repair by hand") from None
        if all(now.artefacts.get(k) == r for k, r in journal["records"].items()):
            for n in journal["had"]:
                _remove(_aside(ckpt, n, pid))
                _remove(_incoming(ckpt, n, pid))
            notes.append(f"finished the unpack of pid {pid} killed after its manifest was written")
        else:
            _roll_back(ckpt, pid, journal["had"])
            notes.append(f"rolled back the unpack of pid {pid} killed before its manifest was written")
        j.unlink()
    for p in [*ckpt.glob(".*.incoming-*"), *ckpt.glob("stage3/.*.incoming-*"), *ckpt.glob("baseline/.*.incoming-*")]:
        tail = p.name.rsplit("-", 1)[1]
        if tail.isdigit() and int(tail) != os.getpid() and not pid_alive(int(tail)):
            _remove(p)
    return notes


def _copy(src: Path, dst: Path) -> None:
    shutil.copyfile(src, dst)
    with open(dst, "rb+") as f:
        os.fsync(f.fileno())


def commit(accepted: list[Accepted], repo: Path, committed: Manifest) -> None:
    """Stage every accepted expert folder, swap them all in, write the manifest last; all or nothing."""
    ckpt, pid = repo / "checkpoints", os.getpid()
    todo = [a for a in accepted if a.new]
    if not todo:
        return
    had = {a.dest: os.path.lexists(ckpt / a.dest) for a in todo}
    journal = _journal(ckpt, pid)
    try:
        for a in todo:
            inc = _incoming(ckpt, a.dest, pid)
            _remove(inc)
            inc.mkdir(parents=True)
            for member, path in a.to_install().items():
                _copy(path, inc / member)
        atomic_write_text(journal, json.dumps({"had": had, "records": {a.key: a.record for a in todo}}))
        for a in todo:
            if had[a.dest]:
                os.rename(ckpt / a.dest, _aside(ckpt, a.dest, pid))
            os.rename(_incoming(ckpt, a.dest, pid), ckpt / a.dest)
        for a in todo:
            committed.artefacts[a.key] = a.record
        committed.save(ckpt / MANIFEST_FILE)
    except BaseException as e:
        with contextlib.suppress(OSError):
            _roll_back(ckpt, pid, had)
            journal.unlink(missing_ok=True)
        if isinstance(e, OSError) and not isinstance(e, WriteFailed):
            raise WriteFailed(e.errno, f"{ckpt}: {e.strerror or e} while applying results; nothing applied") from e
        raise
    for a in todo:
        shutil.rmtree(_aside(ckpt, a.dest, pid), ignore_errors=True)
    journal.unlink(missing_ok=True)


def _summary(a: Accepted) -> str:
    rec, ev = a.record, a.record.get("eval") or {}
    if not a.new:
        return f"{a.key}: already applied (iteration {rec['iterations']}); nothing changed"
    parts_note = f", {sum(bool(PART_NAME.search(n)) for n in a.installed)} parts" if a.installed else ""
    if a.stage == BASELINE:
        tasks = "; ".join(f"{t} success {v['success_rate']:.1%}" for t, v in ev.items()) or "no eval"
        b = rec["budget"]["train_seconds"]
        return (
            f"{a.key}: iteration {rec['iterations']}, {rec['gpu_seconds']:.0f} GPU-s{parts_note}, budget {b:.0f} s "
            f"({'spent' if rec['at_goal'] else 'not spent'}); {tasks}; logs in {a.logs}"
        )
    return (
        f"{a.key}: iteration {rec['iterations']}, {rec['gpu_seconds']:.0f} GPU-s{parts_note}, "
        + (
            f"success {ev['success_rate']:.1%}" + (f", MPJPE {ev['mpjpe_m']:.3f} m" if "mpjpe_m" in ev else "")
            if ev
            else "no eval"
        )
        + (" (at goal)" if rec["at_goal"] else "")
        + f"; logs in {a.logs}"
    )


def write_table_reports(accepted: list[Accepted], tables_dir: Path) -> list[str]:
    """Each baseline with its budget spent: its reports as ``tables_dir/<method>_<task>_s<seed>.json``, and each
    Stage-III task's evaluation on the training rooms as CHIP's row (``chip_<task>_s<seed>.json``): what
    ``scripts/tables.py`` reads; also for a record already applied, so a repeated unpack repairs a missing one."""
    from chip.baselines.tables import report_path  # pure: run ids and report paths of the tables

    lines = []
    for a in accepted:
        if a.stage == 3 and a.installed is not None and "eval.json" in a.installed:
            data = a.installed["eval.json"].read_bytes()
            rep = json.loads(data)
            if rep.get("task") != a.name or rep.get("split") != "train" or not isinstance(rep.get("seed"), int):
                lines.append(
                    f"{a.key}: not written to the tables (its eval.json is not task={a.name} split=train with a seed)"
                )
                continue
            dst = report_path(tables_dir, f"chip_{a.name}", rep["seed"])
            dst.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(dst, data.decode())
            lines.append(f"{a.key}: report -> {dst} (CHIP's row; python scripts/tables.py renders it)")
            continue
        if a.stage != BASELINE:
            continue
        if not a.record["at_goal"]:
            lines.append(f"{a.key}: not written to the tables (budget not spent or not evaluated)")
            continue
        for key in sorted(k for k in a.record["files"] if k.startswith("eval_")):
            task = key.removeprefix("eval_")
            data = a.installed[f"{key}.json"].read_bytes()
            dst = report_path(tables_dir, table_run_id(a.name, task), json.loads(data)["seed"])
            dst.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(dst, data.decode())
            lines.append(f"{a.key}: {task} report -> {dst} (python scripts/tables.py renders it)")
    return lines


def apply_results(
    folders: list[Path], repo: Path, logs_dirs: list[Path | None] | None = None, tables_dir: Path | None = None
) -> list[str]:
    """Validate every folder, then apply them all in one transaction; returns one line per archive.

    ``logs_dirs[i]``: where folder ``i``'s logs go, ``<logs_dir>/<archive stem>`` (default ``repo/runs/pipeline``);
    ``tables_dir``: where the baselines' reports go (default ``repo/docs/results/tables``).
    """
    ckpt = repo / "checkpoints"
    ckpt.mkdir(parents=True, exist_ok=True)
    notes = recover(ckpt)
    try:
        committed = Manifest.load(ckpt / MANIFEST_FILE)
    except ManifestError as e:
        raise ResultError(str(e)) from None
    logs_dirs = logs_dirs or [None] * len(folders)
    with tempfile.TemporaryDirectory(prefix="chip_results_") as scratch:
        accepted: list[Accepted] = []
        for i, (folder, logs) in enumerate(zip(folders, logs_dirs, strict=True)):
            logs = logs or repo / "runs" / "pipeline"
            for a in validate_folder(Path(folder), committed, Path(scratch) / str(i), logs):
                twin = next((b for b in accepted if b.key == a.key), None)
                if twin is not None:
                    raise ResultError(f"{a.archive}: {a.key} is also in {twin.archive}; one result per artefact")
                accepted.append(a)
        commit(accepted, repo, committed)
        for a in accepted:
            if a.new:
                a.logs.mkdir(parents=True, exist_ok=True)
                for member, path in a.files.items():
                    if member in LOG_MEMBERS or TB_MEMBER.fullmatch(member):
                        shutil.copyfile(path, a.logs / member)
        tables = write_table_reports(accepted, tables_dir or repo / "docs" / "results" / "tables")
    if not accepted:
        notes.append(f"no stage<k>_<name>.tar.gz in {', '.join(map(str, folders))}; nothing applied")
    return notes + [_summary(a) for a in accepted] + tables


def unpack_outputs(out: Path, repo: Path, logs_dir: Path | None = None, tables_dir: Path | None = None) -> list[str]:
    """``apply_results`` of one runner's ``out`` folder."""
    return apply_results([out], repo, [logs_dir], tables_dir)


def print_unpack(unpack: Callable[[Path, Path], list[str]], directory: Path, repo: Path) -> int:
    """The ``unpack DIR`` command of ``scripts/gpu/*.py``: its lines, or one ``error:`` line (exit 1) when the
    results are refused (nothing applied)."""
    try:
        lines = unpack(directory, repo)
    except (ResultError, WriteFailed) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for line in lines:
        print(line)
    return 0
