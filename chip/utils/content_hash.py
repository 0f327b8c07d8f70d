"""A content hash of a checkpoint's state: sha256 over every tensor's dtype, shape and bytes and every other
value's canonical form, in sorted key order. Written into a checkpoint (``CONTENT_HASH_KEY``) by the stages that
save it and verified on load, so a file whose bytes changed after writing (disk corruption, a partial copy
that still unpickles, an edit) is refused instead of trained on.

Hashed: every key except the hash itself, ``config_yaml`` (a rendering of ``config``) and ``schema_version``
(set by the writer). Imports nothing of chip.
"""

from __future__ import annotations

import hashlib

import torch

CONTENT_HASH_KEY = "content_sha256"
UNHASHED = (CONTENT_HASH_KEY, "config_yaml", "schema_version")


class ContentHashError(ValueError):
    """A checkpoint's content does not match the hash written with it."""


def _feed(h, value) -> None:
    if torch.is_tensor(value):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    elif isinstance(value, dict):
        h.update(b"{")
        for k in sorted(value, key=lambda k: (type(k).__name__, str(k))):
            h.update(f"{type(k).__name__}:{k}=".encode())
            _feed(h, value[k])
        h.update(b"}")
    elif isinstance(value, (list, tuple)):  # a tuple may come back as a list: one tag for both
        h.update(b"[")
        for v in value:
            _feed(h, v)
        h.update(b"]")
    else:
        h.update(f"{type(value).__name__}:{value!r};".encode())


def content_hash(state: dict) -> str:
    """Hex sha256 of ``state`` without the keys in ``UNHASHED``."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in state.items() if k not in UNHASHED})
    return h.hexdigest()


def verify_content_hash(ckpt: dict, path) -> bool:
    """True when the checkpoint's hash matches its content, False when it carries none (written before hashes);
    raises ``ContentHashError`` naming ``path`` on a mismatch."""
    stored = ckpt.get(CONTENT_HASH_KEY)
    if stored is None:
        return False
    if content_hash(ckpt) != stored:
        raise ContentHashError(
            f"checkpoint {path}: content does not match its sha256 {stored[:12]}… (corrupted "
            "or modified after writing); use another checkpoint or retrain"
        )
    return True
