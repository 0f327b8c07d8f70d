"""Checkpoint IO: atomic writes (tmp + fsync + os.replace), schema version, embedded resolved config.

A checkpoint is one ``torch.save`` dict::

    {"schema_version": SCHEMA_VERSION, "kind": "chip.stage1", "config": <resolved config as plain dict>,
     "config_yaml": <same, as yaml text>, "iteration": int, ...state dicts...}

A run killed mid-write leaves only a hidden ``.<name>.<pid>.tmp`` file behind (removed by ``clean_stale_tmp``
at the next start); the previous checkpoint stays intact. Checkpoints are loaded with
``torch.load(weights_only=True)``: only tensors, dicts, lists, strings and numbers, never pickled code.
"""

from __future__ import annotations

import io
import os
import re
import socket
from pathlib import Path

import torch
import yaml

SCHEMA_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is unreadable, of another schema or kind, or does not fit the current config."""


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a same-directory temp file, fsync, then ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # an exception or a signal mid-write: the old file stays, the partial one goes
        tmp.unlink(missing_ok=True)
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

    def acquire(self) -> RunDirLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = f"{os.getpid()} {socket.gethostname()}\n"
        for _ in range(2):  # second try after removing a stale lock
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self.path.read_text(errors="replace").split()
                pid = int(owner[0]) if owner and owner[0].isdigit() else -1
                host = owner[1] if len(owner) > 1 else "?"
                if host == socket.gethostname() and pid > 0 and not pid_alive(pid):
                    print(f"[lock] removing stale lock {self.path} of dead process {pid}")
                    self.path.unlink(missing_ok=True)
                    continue
                raise RunDirLocked(
                    f"{self.path}: run directory is in use by process {pid} on host {host}; wait for it, pass "
                    "another run_dir=, or delete the lock file if that process is gone"
                ) from None
            with os.fdopen(fd, "w") as f:
                f.write(me)
            self.held = True
            return self
        raise RunDirLocked(f"{self.path}: could not take the lock")

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> RunDirLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def save_checkpoint(path: str | Path, state: dict, config: dict, kind: str, iteration: int) -> Path:
    """Atomically save ``state`` with the schema version, ``kind``, ``iteration`` and the resolved ``config``."""
    payload = {
        "schema_version": SCHEMA_VERSION,
        "kind": kind,
        "iteration": int(iteration),
        "config": config,
        "config_yaml": yaml.safe_dump(config, sort_keys=False),
        **state,
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path, kind: str, map_location: str = "cpu") -> dict:
    """Load and validate a checkpoint of ``kind``; raises ``CheckpointError`` with the reason."""
    path = Path(path)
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
    return ckpt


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
