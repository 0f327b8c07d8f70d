"""Checkpoint IO: atomic writes (tmp + fsync + os.replace), schema version, embedded resolved config.

A checkpoint is one ``torch.save`` dict::

    {"schema_version": SCHEMA_VERSION, "kind": "chip.stage1", "config": <resolved config as plain dict>,
     "config_yaml": <same, as yaml text>, "iteration": int, ...state dicts...}

A run killed mid-write leaves only a ``*.tmp`` file behind; the previous checkpoint stays intact.
"""

from __future__ import annotations

import io
import os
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
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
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
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means an unreadable file
        raise CheckpointError(f"checkpoint {path} is not readable ({type(e).__name__}: {e})") from e
    if not isinstance(ckpt, dict) or "schema_version" not in ckpt:
        raise CheckpointError(f"checkpoint {path}: field 'schema_version' missing; not a CHIP checkpoint")
    if ckpt["schema_version"] != SCHEMA_VERSION:
        raise CheckpointError(
            f"checkpoint {path}: field 'schema_version' is {ckpt['schema_version']}, expected {SCHEMA_VERSION}"
        )
    if ckpt.get("kind") != kind:
        raise CheckpointError(f"checkpoint {path}: field 'kind' is {ckpt.get('kind')!r}, expected {kind!r}")
    return ckpt


def prune_checkpoints(run_dir: str | Path, pattern: str, keep: int) -> None:
    """Delete all but the ``keep`` newest (by iteration number in the name) files matching ``pattern``."""
    if keep <= 0:
        return

    def it(p: Path) -> int:
        digits = "".join(ch for ch in p.stem if ch.isdigit())
        return int(digits) if digits else -1

    files = sorted(Path(run_dir).glob(pattern), key=it)
    for p in files[:-keep]:
        p.unlink(missing_ok=True)
