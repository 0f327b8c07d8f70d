"""Checkpoint IO: atomic writes (tmp + fsync + os.replace), schema version, embedded resolved config.

A checkpoint is one ``torch.save`` dict::

    {"schema_version": SCHEMA_VERSION, "kind": "chip.stage1", "config": <resolved config as plain dict>,
     "config_yaml": <same, as yaml text>, "iteration": int, ...state dicts..., "content_sha256": <hex>}

``content_sha256`` (``chip.utils.content_hash``) covers everything but the yaml rendering and the schema
version; ``load_checkpoint`` refuses a file whose content no longer matches it (every kind).

A run killed mid-write leaves only a hidden ``.<name>.<pid>.tmp`` file behind (removed by ``clean_stale_tmp``
at the next start); the previous checkpoint stays intact. A write that fails for want of space or permission
raises ``WriteFailed`` (one line naming the file; the previous file intact). Checkpoints are loaded with
``torch.load(weights_only=True)``: only tensors, dicts, lists, strings and numbers, never pickled code.

Never losing or mixing runs (for every stage's training loop and CLI):

- ``IterationSnapshot``: the state of the last *finished* iteration, cloned on its device at the end of each
  iteration; an interrupt saves that (``unsaved()``), never the live, half-updated state, and saves nothing when
  that iteration is already on disk or none has finished.
- ``refuse_existing_run(run_dir)``: a fresh run (no resume) into a directory that already holds a run stops.
- ``refuse_to_replace(path, expected_kind)``: an output path may replace only a file of its own kind (the
  ``kind`` field of a CHIP JSON/YAML/checkpoint, or a video for ``VIDEO_KIND``), never e.g. a checkpoint.
- ``check_writable_dir(dir)``: create and probe an output directory up front (file in the way, read-only).
- ``check_name_lengths(path)``: a name over the file system's limits is refused up front (both calls above run it).
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import re
import socket
import tempfile
from pathlib import Path

import torch
import yaml

from chip.utils.content_hash import CONTENT_HASH_KEY, ContentHashError, content_hash, verify_content_hash

SCHEMA_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is unreadable, of another schema or kind, or does not fit the current config."""


class WriteFailed(OSError):
    """A write failed for a reason the user can fix (disk full, quota, read-only, permission, a file in the way);
    the message is one line naming the path, and the previous file is intact."""

    def __str__(self) -> str:  # the message only, no "[Errno N]"
        return str(self.strerror)


class OutputExists(ValueError):
    """An output path holds something this command did not create (another run, a file of another kind)."""


# errno -> what to tell the user (the write failures that are not bugs)
_WRITE_ERRNO = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ENOTDIR: "a parent is a file, not a directory",
    errno.EEXIST: "a file is in the way of a directory",
    errno.EISDIR: "it is a directory",
}


def _write_failed(path: Path, e: OSError, what: str = "writing") -> WriteFailed:
    reason = _WRITE_ERRNO.get(e.errno, e.strerror or type(e).__name__)
    return WriteFailed(e.errno, f"{path}: {reason} while {what} it; any previous file there is unchanged")


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a same-directory temp file, fsync, then ``os.replace``.

    A full disk, a quota, a read-only or forbidden directory, or a file in the way raise ``WriteFailed`` (one
    line); the previous ``path`` is untouched and the temp file removed.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:  # an exception or a signal mid-write: the old file stays, the partial one goes
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(e, OSError) and not isinstance(e, WriteFailed) and e.errno in _WRITE_ERRNO:
            raise _write_failed(path, e) from e
        raise
    try:  # persist the rename itself
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """``atomic_write_bytes`` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


_TMP_RE = re.compile(r"^\..+\.(\d+)\.tmp$")  # .<name>.<pid>.tmp, as written by atomic_write_bytes


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def clean_stale_tmp(directory: str | Path, recursive: bool = False, pattern: str = ".*.tmp") -> list[Path]:
    """Delete ``.<name>.<pid>.tmp`` files of killed atomic writes (writer pid gone) under ``directory``."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    removed = []
    for p in directory.rglob(pattern) if recursive else directory.glob(pattern):
        m = _TMP_RE.match(p.name)
        if m and p.is_file() and (int(m.group(1)) == os.getpid() or not pid_alive(int(m.group(1)))):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


class RunDirLocked(RuntimeError):
    """Another live process holds the run directory's lock."""


class RunDirLock:
    """Exclusive lock on a run directory: ``<dir>/.lock`` holds "pid host"; a lock of a dead pid is stale.

    Use as a context manager; the lock file is removed on release.
    """

    NAME = ".lock"

    def __init__(self, run_dir: str | Path) -> None:
        self.path = Path(run_dir) / self.NAME
        self.held = False

    def _owner(self) -> tuple[int, str, str]:
        """(pid, host, raw text) of the lock file as it is now; pid -1 when unreadable."""
        try:
            text = self.path.read_text(errors="replace")
        except FileNotFoundError:
            return -1, "?", ""
        owner = text.split()
        pid = int(owner[0]) if owner and owner[0].isdigit() else -1
        return pid, owner[1] if len(owner) > 1 else "?", text

    def _create(self, me: str) -> bool:
        """Create the lock file holding ``me`` whole (a hard link of a written temp file: the name never exists
        empty or half written); False if it exists."""
        tmp = self.path.with_name(f".lock.{id(self)}.{os.getpid()}.tmp")  # pid last: clean_stale_tmp
        tmp.write_text(me)
        try:
            os.link(tmp, self.path)
            return True
        except FileExistsError:
            return False
        except OSError:  # a file system without hard links: an exclusive create, then the content
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                return False
            with os.fdopen(fd, "w") as f:
                f.write(me)
            return True
        finally:
            tmp.unlink(missing_ok=True)

    def acquire(self) -> RunDirLock:
        """Take the lock, or raise ``RunDirLocked`` naming its live owner. A stale lock (dead pid, this host) is
        taken over under an exclusive ``flock`` of the run directory: the lock is re-read under it and removed
        only if it is still the stale one, so of several processes taking over one stale lock exactly one wins."""
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = f"{os.getpid()} {socket.gethostname()}\n"
        for _ in range(3):  # a lock that vanished between our create and our read: try again
            if self._create(me):
                self.held = True
                return self
            pid, host, text = self._owner()
            if host == socket.gethostname() and pid > 0 and not pid_alive(pid):
                dfd = os.open(self.path.parent, os.O_RDONLY)
                try:
                    fcntl.flock(dfd, fcntl.LOCK_EX)  # one takeover at a time (released when dfd closes)
                    if self._owner()[2] == text:  # still the stale lock we saw (not one a rival just took)
                        print(f"[lock] removing stale lock {self.path} of dead process {pid}")
                        self.path.unlink(missing_ok=True)
                        if self._create(me):
                            self.held = True
                            return self
                finally:
                    os.close(dfd)
                continue
            if not text:  # released between our create and our read
                continue
            raise RunDirLocked(
                f"{self.path}: run directory is in use by process {pid} on host {host}; wait for it, pass "
                "another run_dir=, or delete the lock file if that process is gone"
            ) from None
        pid, host, _ = self._owner()
        raise RunDirLocked(f"{self.path}: could not take the lock (held by process {pid} on host {host})")

    def release(self) -> None:
        if self.held:
            if self._owner()[0] == os.getpid():  # only our own lock file
                self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> RunDirLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def save_checkpoint(path: str | Path, state: dict, config: dict, kind: str, iteration: int) -> Path:
    """Atomically save ``state`` with the schema version, ``kind``, ``iteration``, the resolved ``config`` and
    the content hash of all of it (``chip.utils.content_hash``; ``load_checkpoint`` verifies it)."""
    payload = {
        "schema_version": SCHEMA_VERSION,
        "kind": kind,
        "iteration": int(iteration),
        "config": config,
        "config_yaml": yaml.safe_dump(config, sort_keys=False),
        **state,
    }
    payload[CONTENT_HASH_KEY] = content_hash(payload)  # over what is stored (a hash already in state: same)
    buf = io.BytesIO()
    torch.save(payload, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path, kind: str, map_location: str = "cpu") -> dict:
    """Load and validate a checkpoint of ``kind``; raises ``CheckpointError`` with the reason.

    Every consumer (train resume, eval, Stage II's teachers, Stage III's prior, ``export_onnx``,
    ``inspect_skills``, unpack) loads through here, so a checkpoint with a NaN/inf tensor is refused for all of
    them, also when its content hash matches (``nonfinite_tensors``).

    A checkpoint carrying a content hash must match it (bytes changed after writing: refused, naming the
    file); one without a hash (written before hashes existed, e.g. the committed ``checkpoints/*/policy.pt``)
    loads unverified."""
    path = Path(path)
    if path.exists() and not path.is_file():  # /dev/zero, a FIFO, a directory: say what it is
        import stat

        mode = path.stat().st_mode
        what = (
            "a directory"
            if stat.S_ISDIR(mode)
            else "a character device"
            if stat.S_ISCHR(mode)
            else "a FIFO"
            if stat.S_ISFIFO(mode)
            else "a block device"
            if stat.S_ISBLK(mode)
            else "not a regular file"
        )
        raise CheckpointError(f"checkpoint {path} is {what}, not a checkpoint file; pass a model_*.pt or policy.pt")
    if not path.is_file():
        near = sorted(p.name for p in path.parent.glob("*.pt")) if path.parent.is_dir() else []
        hint = f"; checkpoints in {path.parent}: {near}" if near else ""
        raise CheckpointError(f"checkpoint {path} does not exist{hint}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure (incl. refused globals) = unreadable
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise CheckpointError(
            f"checkpoint {path} is not readable as a weights-only checkpoint ({type(e).__name__}: {first})"
        ) from e
    if not isinstance(ckpt, dict) or "schema_version" not in ckpt:
        raise CheckpointError(f"checkpoint {path}: field 'schema_version' missing; not a CHIP checkpoint")
    if ckpt["schema_version"] != SCHEMA_VERSION:
        raise CheckpointError(
            f"checkpoint {path}: field 'schema_version' is {ckpt['schema_version']}, expected {SCHEMA_VERSION}"
        )
    if ckpt.get("kind") != kind:
        raise CheckpointError(f"checkpoint {path}: field 'kind' is {ckpt.get('kind')!r}, expected {kind!r}")
    try:
        verify_content_hash(ckpt, path)
    except ContentHashError as e:
        raise CheckpointError(str(e)) from None
    bad = nonfinite_tensors(ckpt)
    if bad:  # a diverged run saved as it was, or values edited and re-hashed: never acted on or trained on
        more = f" and {len(bad) - 3} more" if len(bad) > 3 else ""
        raise CheckpointError(
            f"checkpoint {path}: non-finite values (NaN/inf) in {', '.join(bad[:3])}{more}; "
            "use an earlier checkpoint of that run"
        )
    return ckpt


def require_state_dicts(ckpt: dict, path: str | Path, fields: tuple[str, ...], what: str = "a resume") -> None:
    """``CheckpointError`` (one line naming the file) unless every one of ``fields`` is a non-empty dict (a
    critic-less or optimizer-less checkpoint cannot continue a run)."""
    bad = [f for f in fields if not isinstance(ckpt.get(f), dict) or not ckpt[f]]
    if bad:
        raise CheckpointError(
            f"checkpoint {path}: {', '.join(bad)} missing or empty; {what} needs {list(fields)} "
            "(a model_*.pt that train.py wrote)"
        )


def weights_mismatch(path: str | Path, e: Exception, what: str = "the model this run builds") -> CheckpointError:
    """One line for a ``load_state_dict`` failure (torch lists each mismatch on a line of its own)."""
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    detail = lines[1] if len(lines) > 1 else lines[0] if lines else type(e).__name__
    more = f" (and {len(lines) - 2} more)" if len(lines) > 2 else ""
    return CheckpointError(f"checkpoint {path}: its weights do not fit {what}: {detail}{more}")


def check_optimizer_state(optimizer: torch.optim.Optimizer, path: str | Path) -> None:
    """``CheckpointError`` if a loaded optimizer's per-parameter state (Adam's moments) has another shape than its
    parameter (``Optimizer.load_state_dict`` does not check; the first step would fail mid-training)."""
    for group in optimizer.param_groups:
        for i, param in enumerate(group["params"]):
            for key, value in optimizer.state.get(param, {}).items():
                if isinstance(value, torch.Tensor) and value.dim() and value.shape != param.shape:
                    raise CheckpointError(
                        f"checkpoint {path}: optimizer_state_dict '{key}' of parameter {i} has "
                        f"shape {list(value.shape)}, the parameter {list(param.shape)}"
                    )


def nonfinite_tensors(obj, prefix: str = "") -> list[str]:
    """Dotted names of the floating-point tensors under ``obj`` (nested dicts / lists) holding NaN or inf."""
    if isinstance(obj, torch.Tensor):
        return [prefix or "<tensor>"] if obj.is_floating_point() and not bool(torch.isfinite(obj).all()) else []
    if isinstance(obj, dict):
        return [n for k, v in obj.items() for n in nonfinite_tensors(v, f"{prefix}.{k}" if prefix else str(k))]
    if isinstance(obj, (list, tuple)):
        return [n for i, v in enumerate(obj) for n in nonfinite_tensors(v, f"{prefix}[{i}]")]
    return []


def prune_checkpoints(written: list[Path], keep: int) -> list[Path]:
    """Delete the oldest of ``written`` (this run's own checkpoints, in write order) beyond the ``keep`` newest.

    Only files in ``written`` are touched (never one the run did not write, e.g. the one it resumed from or a
    ``model_best.pt``), and the newest is always kept. Returns the remaining list.
    """
    if keep <= 0:
        return written
    keep = max(keep, 1)
    for p in written[:-keep]:
        Path(p).unlink(missing_ok=True)
    return written[-keep:]


# ------------------------------------------------------------------------------------------- interrupts
def clone_state(obj):
    """A deep copy of nested dicts / lists / tuples in which every tensor is a detached clone (same device)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().clone()
    if isinstance(obj, dict):
        return {k: clone_state(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(clone_state(v) for v in obj)
    return obj  # numbers, strings, None: immutable


class IterationSnapshot:
    """The checkpoint state of the last *finished* training iteration, for the save on an interrupt.

    An interrupt can land mid-rollout (normalisers already moved) or mid-update (weights and optimizer half
    stepped); saving the live state then would write a state no iteration ever had under that iteration's
    name. A training loop instead calls ``record(it, state)`` right after iteration ``it`` finished (the tensors
    are cloned on their device: for Stage I's networks a few MB and well under a millisecond on a GPU), and
    ``mark_saved(it, path)`` after each regular checkpoint. On an interrupt, ``unsaved()`` is what to write:
    ``(iteration, state)`` of the last finished iteration, or None when that one is already on disk or no
    iteration has finished (then nothing new is written). Usage::

        snap = IterationSnapshot()
        for it in range(start, end):
            rollout(); update()
            snap.record(it, checkpoint_state())
            if it % save_interval == 0:
                snap.mark_saved(it, save(f"model_{it}.pt", it, checkpoint_state()))
        ...
        except KeyboardInterrupt:
            if (pending := snap.unsaved()) is not None:
                save(f"model_{pending[0]}.pt", *pending)

    ``record`` swaps in the new snapshot only once its copy is complete, so an interrupt inside ``record`` leaves
    the previous finished iteration's snapshot.
    """

    def __init__(self) -> None:
        self._latest: tuple[int, dict] | None = None
        self.saved_iteration: int | None = None  # newest iteration known to be on disk
        self.saved_path: Path | None = None

    def record(self, iteration: int, state: dict) -> None:
        """Keep a clone of ``state`` as the state after iteration ``iteration`` finished."""
        snapshot = (int(iteration), clone_state(state))
        self._latest = snapshot  # one assignment: never a half-copied snapshot

    def mark_saved(self, iteration: int, path: str | Path | None = None) -> None:
        """A checkpoint of the finished iteration ``iteration`` is on disk (at ``path``)."""
        self.saved_iteration, self.saved_path = int(iteration), None if path is None else Path(path)

    @property
    def iteration(self) -> int | None:
        """The last finished iteration (None before the first one finished)."""
        return None if self._latest is None else self._latest[0]

    def unsaved(self) -> tuple[int, dict] | None:
        """``(iteration, state)`` of the last finished iteration if it is not on disk yet, else None."""
        if self._latest is None or self._latest[0] == self.saved_iteration:
            return None
        return self._latest


# ------------------------------------------------------------------------------------------- output paths
RUN_MARKERS = ("config.yaml", "config_history.yaml", "policy.pt", "model_*.pt", "events.out.tfevents*")


def existing_run_files(run_dir: str | Path, markers: tuple[str, ...] = RUN_MARKERS) -> list[str]:
    """Names of the files in ``run_dir`` that show it holds a run (sorted; empty if none or no directory)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    return sorted({p.name for m in markers for p in run_dir.glob(m)})


def refuse_existing_run(run_dir: str | Path, markers: tuple[str, ...] = RUN_MARKERS) -> None:
    """Raise ``OutputExists`` if ``run_dir`` already holds a run (a fresh run would mix its files with it)."""
    found = existing_run_files(run_dir, markers)
    if found:
        shown = ", ".join(found[:4]) + (f", ... ({len(found)} files)" if len(found) > 4 else "")
        raise OutputExists(
            f"run_dir {run_dir} already holds a run ({shown}); pass resume=<one of its model_*.pt> to continue "
            "it, or another run_dir= for a new run"
        )


_MODEL_RE = re.compile(r"^model_(\d+)\.pt$")


def newer_checkpoints(run_dir: str | Path, iteration: int) -> list[str]:
    """Names of the ``model_<k>.pt`` in ``run_dir`` with ``k > iteration``, by iteration."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    found = [(int(m.group(1)), p.name) for p in run_dir.iterdir() if (m := _MODEL_RE.match(p.name))]
    return [name for k, name in sorted(found) if k > int(iteration)]


def refuse_resume_overwrite(run_dir: str | Path, resume: str | Path, iteration: int) -> None:
    """Raise ``OutputExists`` when a resume from ``resume`` (a checkpoint of ``iteration``) into ``run_dir``
    would write over checkpoints newer than it there: the same run's (``resume=run/model_0.pt`` beside
    ``model_1.pt``) or another run's (``resume=A/model_0.pt run_dir=B`` with ``B/model_1.pt``). Call it before the
    run's setup and again under the run-dir lock."""
    newer = newer_checkpoints(run_dir, iteration)
    if not newer:
        return
    shown = ", ".join(newer[:4]) + (f", ... ({len(newer)} files)" if len(newer) > 4 else "")
    same = Path(resume).resolve().parent == Path(run_dir).resolve()
    whose = "its run has" if same else "holds"
    raise OutputExists(
        f"resume={resume} continues after iteration {iteration}, but run_dir {run_dir} {whose} newer checkpoints "
        f"({shown}) that it would overwrite; resume from {newer[-1]} of {run_dir}, or pass another (empty) "
        f"run_dir= to branch from iteration {iteration}"
    )


def rng_state(*generators: torch.Generator) -> dict:
    """The random streams a training run draws from: torch's global CPU (and current CUDA) generator and
    ``generators`` (e.g. the env's), as CPU byte tensors for a checkpoint; ``restore_rng_state`` continues them."""
    state = {"torch": torch.get_rng_state(), "generators": [g.get_state() for g in generators]}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def restore_rng_state(saved: dict | None, seed: int, iteration: int, *generators: torch.Generator) -> bool:
    """Continue the streams of ``rng_state`` (a resume draws what the uninterrupted run would have drawn next,
    never the seed's first numbers again); a checkpoint without them (older, or another rank's) reseeds every
    stream from ``(seed, iteration)`` instead of ``seed``. True when the saved streams were restored."""
    if isinstance(saved, dict) and len(saved.get("generators", ())) == len(generators):
        torch.set_rng_state(saved["torch"].cpu())
        if "cuda" in saved and torch.cuda.is_available():
            torch.cuda.set_rng_state(saved["cuda"].cpu())
        for g, s in zip(generators, saved["generators"], strict=True):
            g.set_state(s.cpu())
        return True
    derived = (int(seed) * 1_000_003 + int(iteration) + 1) % 2**63
    torch.manual_seed(derived)
    for i, g in enumerate(generators):
        g.manual_seed((derived + 7919 * (i + 1)) % 2**63)
    return False


VIDEO_KIND = "video"  # MP4 / GIF files, recognised by their magic bytes


def written_kind(path: str | Path) -> str | None:
    """What CHIP wrote at ``path``: the ``kind`` field of a JSON object, YAML mapping or checkpoint,
    ``VIDEO_KIND`` for an MP4/GIF, else None (not a CHIP file, or unreadable). Reads only what it needs."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError:
        return None
    if head[4:8] == b"ftyp" or head[:4] == b"GIF8":
        return VIDEO_KIND
    if head[:2] == b"PK":  # a torch zip checkpoint
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        except Exception:  # noqa: BLE001 - not a readable checkpoint: not ours to replace
            return None
        return ckpt.get("kind") if isinstance(ckpt, dict) else None
    if path.stat().st_size > 64 * 2**20:
        return None
    text = path.read_text(errors="replace")
    for parse in (json.loads, yaml.safe_load):
        try:
            doc = parse(text)
        except Exception:  # noqa: BLE001 - try the next format
            continue
        if isinstance(doc, dict) and isinstance(doc.get("kind"), str):
            return doc["kind"]
    return None


def refuse_to_replace(path: str | Path, expected_kind: str, what: str = "output") -> Path:
    """Raise ``OutputExists`` unless ``path`` is absent or a file of ``expected_kind`` (``written_kind``).

    Call it before the work that produces the output (e.g. an eval's rollout), so a
    wrong ``output=`` (a checkpoint, a corpus file, a directory) is refused at once and never replaced.
    """
    path = Path(path)
    check_name_lengths(path, what, atomic=True)  # the report is written after the work: its name must fit now
    if not path.exists() and not path.is_symlink():
        return path
    if path.is_dir():
        raise OutputExists(f"{what} {path} is a directory; pass a file path")
    found = written_kind(path) if path.is_file() else None
    if found != expected_kind:
        looks = f"a CHIP '{found}' file" if found else "not a file this command wrote"
        raise OutputExists(
            f"{what} {path} exists and is {looks} (expected '{expected_kind}'); refusing to replace it: pass "
            "another path or delete it first"
        )
    return path


def _fs_limit(path: Path, name: str, default: int) -> int:
    """``os.pathconf(name)`` of the nearest existing ancestor of ``path`` (``default`` where none answers)."""
    for p in (path, *path.parents):
        try:
            return int(os.pathconf(p, name))
        except (OSError, ValueError):
            continue
    return default


def check_name_lengths(path: str | Path, what: str = "output", atomic: bool = False) -> Path:
    """``WriteFailed`` (one line) if a component of ``path`` is longer than the file system allows (NAME_MAX,
    255 bytes on ext4/xfs/tmpfs) or the whole path than PATH_MAX; ``atomic``: also the temp file
    ``.<name>.<pid>.tmp`` that ``atomic_write_bytes`` writes beside it. Call it before the work whose result
    goes there (an eval's report is written after its rollout)."""
    path = Path(path).absolute()
    name_max = _fs_limit(path, "PC_NAME_MAX", 255)
    names = [(part, len(os.fsencode(part))) for part in path.parts[1:]]
    if atomic:
        tmp = f".{path.name}.{os.getpid()}.tmp"
        names.append((tmp, len(os.fsencode(tmp))))

    def short(text: str, n: int) -> str:
        return text if len(text) <= n else f"{text[:n]}…"

    for i, (part, n) in enumerate(names):
        if n > name_max:
            extra = " with its temp file's '.' and '.<pid>.tmp'" if atomic and i == len(names) - 1 else ""
            raise WriteFailed(
                errno.ENAMETOOLONG,
                f"{what} {short(str(path), 80)}: the name {short(part, 24)} is {n} "
                f"bytes{extra}, over the file system's limit of {name_max} bytes for one name; pass a "
                "shorter name",
            )
    path_max = _fs_limit(path, "PC_PATH_MAX", 4096)
    if len(os.fsencode(str(path))) + (len(str(os.getpid())) + 6 if atomic else 0) >= path_max:
        raise WriteFailed(
            errno.ENAMETOOLONG,
            f"{what} {short(str(path), 80)}: the path is over the file system's "
            f"limit of {path_max} bytes; pass a shorter path",
        )
    return path


def check_writable_dir(directory: str | Path, what: str = "output directory") -> Path:
    """Create ``directory`` (and parents) and prove a file can be written in it; ``WriteFailed`` (one line)
    if a file is in the way, it is read-only, or the disk refuses. Call it before long work."""
    directory = Path(directory)
    check_name_lengths(directory, what)  # before exists(): a name over NAME_MAX raises there on some Pythons
    if directory.exists() and not directory.is_dir():
        raise WriteFailed(errno.ENOTDIR, f"{what} {directory} is a file, not a directory; pass a directory path")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".write_probe.", suffix=f".{os.getpid()}.tmp"):
            pass
    except OSError as e:
        raise WriteFailed(
            e.errno, f"{what} {directory} is not writable ({_WRITE_ERRNO.get(e.errno, e.strerror)})"
        ) from e
    return directory
