"""A corpus's content hash: the same clips give the same hash however (and wherever) they were built.

Hashed: ``corpus.yaml`` (its bytes) and every ``*.npz`` clip under the corpus (by relative path; per array its
name, dtype, shape and bytes, so zip timestamps and compression do not count). Not hashed: the reports
(``stats.json``, ``stats.md``, ``quality.json``) and other files. ``make_data.py`` stores the hash in
``stats.json`` (``content_hash``), ``fetch_real_motions.py`` updates it; a GPU hold refuses a host corpus whose
hash differs from the one it was given (``chip/pipeline/hold.py``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

CORPUS_YAML = "corpus.yaml"
STATS_FILE = "stats.json"
HASH_KEY = "content_hash"


def clip_digest(path: Path) -> bytes:
    """sha256 of one clip's arrays (names sorted; dtype, shape, bytes of each)."""
    h = hashlib.sha256()
    with np.load(path, allow_pickle=False) as z:
        for name in sorted(z.files):
            a = np.ascontiguousarray(z[name])
            h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
            h.update(a.tobytes())
    return h.digest()


def corpus_fingerprint(root: str | Path) -> str:
    """``sha256:<hex>`` of the corpus at ``root`` (see the module docstring)."""
    root = Path(root)
    yaml_path = root / CORPUS_YAML
    if not yaml_path.is_file():
        raise FileNotFoundError(f"{yaml_path} missing: not a corpus folder")
    h = hashlib.sha256(b"chip-corpus-v1|")
    h.update(yaml_path.read_bytes())
    for p in sorted(root.rglob("*.npz"), key=lambda q: q.relative_to(root).as_posix()):
        rel = p.relative_to(root).as_posix()
        if any(part.startswith(".") for part in p.relative_to(root).parts):
            continue  # a build or tmp folder of a killed run
        h.update(f"|{rel}|".encode())
        h.update(clip_digest(p))
    return "sha256:" + h.hexdigest()


def record_fingerprint(root: str | Path) -> str:
    """Compute the hash and store it in ``root/stats.json`` (created with only the hash if missing); returns it."""
    from chip.utils.checkpoint import atomic_write_text

    root = Path(root)
    fp = corpus_fingerprint(root)
    stats_path = root / STATS_FILE
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    stats[HASH_KEY] = fp
    atomic_write_text(stats_path, json.dumps(stats, indent=2))
    return fp


def recorded_fingerprint(root: str | Path) -> str | None:
    """The hash ``stats.json`` holds, or None."""
    try:
        return json.loads((Path(root) / STATS_FILE).read_text()).get(HASH_KEY)
    except (OSError, ValueError, AttributeError):
        return None


if __name__ == "__main__":
    import sys

    for arg in sys.argv[1:] or ["data/corpus"]:
        print(corpus_fingerprint(arg), arg)
