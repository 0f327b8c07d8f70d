"""A parts store for artefacts too large for one file of a GPU call (≤ 16 MB per returned file, issue 28 §4).

``split(path, out_dir)`` cuts a file into ``<name>.part000``, ``<name>.part001``, … (15 MiB each, the last one
shorter) and writes the index ``<name>.parts.json`` last, every file atomically::

    {"kind": "chip.parts", "schema_version": 1, "name": "prior.pt", "size": 33554432, "sha256": <hex>,
     "part_bytes": 15728640, "parts": [{"name": "prior.pt.part000", "size": 15728640, "sha256": <hex>}, ...]}

``join(index, dest)`` checks every part (present, recorded size, recorded sha256) and the whole hash before it
writes ``dest`` atomically; ``verify(index)`` runs the same checks without writing; ``parts_of(index)`` lists
the part files (what an upload carries besides the index). Parts live next to their index and have flat
names. Every refusal is one line (``PartsError``) naming the part, or the index and its field.

Stage II for Stage III: ``to_bfloat16`` / ``to_float32`` cast a state dict's floating tensors (integer and
bool buffers untouched; the input normalisers' statistics stay float32 by default); ``save_stage2_bf16`` writes
the fields of a Stage-II checkpoint that Stage III reads, weights in bfloat16 (about half the float32 size,
no optimizer state); ``load_stage2_bf16`` loads it with float32 weights. Figures: ``docs/stage2.md``.
Imports nothing of the layers the runner launches (only ``chip.utils``).
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import torch

from chip.utils.checkpoint import atomic_write_bytes, atomic_write_text, load_checkpoint, save_checkpoint

PARTS_SCHEMA_VERSION = 1
PARTS_KIND = "chip.parts"
PART_BYTES = 15 * 2**20  # under the 16 MB a GPU call returns per file
INDEX_SUFFIX = ".parts.json"
_HEX64 = re.compile(r"^[0-9a-f]{64}$")


class PartsError(ValueError):
    """A parts index is unreadable or malformed, or a part is missing or corrupt; one line naming it."""


def index_name(name: str) -> str:
    """The index file name of an artefact ``name``: ``<name>.parts.json``."""
    return name + INDEX_SUFFIX


def part_name(name: str, i: int) -> str:
    """The file name of part ``i`` of artefact ``name``: ``<name>.part000`` …"""
    return f"{name}.part{i:03d}"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _short(h: str) -> str:
    return f"{h[:12]}…"


# ------------------------------------------------------------------------------------------- split
def split(path: str | Path, out_dir: str | Path, part_bytes: int = PART_BYTES) -> Path:
    """Write ``path`` as parts of at most ``part_bytes`` bytes and their index into ``out_dir``; returns the index.

    The parts are written first and the index last, so an index on disk always names complete parts; parts of a
    previous, longer split of the same name that the new index does not name are removed after it is written.
    """
    path, out_dir = Path(path), Path(out_dir)
    if isinstance(part_bytes, bool) or not isinstance(part_bytes, int) or part_bytes < 1:
        raise PartsError(f"split {path}: part_bytes must be a positive integer, got {part_bytes!r}")
    if not path.is_file():
        raise PartsError(f"split {path}: not a file")
    data = path.read_bytes()
    parts = []
    for i, start in enumerate(range(0, len(data), part_bytes)):
        chunk = data[start : start + part_bytes]
        name = part_name(path.name, i)
        atomic_write_bytes(out_dir / name, chunk)
        parts.append({"name": name, "size": len(chunk), "sha256": _sha256(chunk)})
    index = {
        "kind": PARTS_KIND,
        "schema_version": PARTS_SCHEMA_VERSION,
        "name": path.name,
        "size": len(data),
        "sha256": _sha256(data),
        "part_bytes": part_bytes,
        "parts": parts,
    }
    index_path = atomic_write_text(out_dir / index_name(path.name), json.dumps(index, indent=1) + "\n")
    named = {p["name"] for p in parts}
    stale = re.compile(re.escape(path.name) + r"\.part\d{3,}$")
    for p in out_dir.iterdir():
        if stale.match(p.name) and p.name not in named and p.is_file():
            p.unlink()
    return index_path


# ------------------------------------------------------------------------------------------- the index
def _flat_name(index_path: Path, field: str, value) -> str:
    if not isinstance(value, str) or value in ("", ".") or any(c in value for c in ("/", "\\", "..", "\0")):
        raise PartsError(f"{index_path}: field '{field}' is {value!r}, not a flat file name")
    return value


def _size(index_path: Path, field: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise PartsError(f"{index_path}: field '{field}' is {value!r}, not a byte count >= 0")
    return value


def _hex(index_path: Path, field: str, value) -> str:
    if not isinstance(value, str) or not _HEX64.match(value):
        raise PartsError(f"{index_path}: field '{field}' is {value!r}, not a sha256 hex digest")
    return value


def read_index(index_path: str | Path) -> dict:
    """The validated index at ``index_path`` (``PartsError`` naming the file or field otherwise)."""
    index_path = Path(index_path)
    try:
        index = json.loads(index_path.read_text())
    except FileNotFoundError:
        raise PartsError(f"{index_path}: index missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PartsError(f"{index_path}: unreadable index ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    if not isinstance(index, dict):
        raise PartsError(f"{index_path}: not a parts index (a JSON {type(index).__name__}, expected an object)")
    if index.get("schema_version") != PARTS_SCHEMA_VERSION:
        raise PartsError(
            f"{index_path}: field 'schema_version' is {index.get('schema_version')!r}, expected {PARTS_SCHEMA_VERSION}"
        )
    if index.get("kind") != PARTS_KIND:
        raise PartsError(f"{index_path}: field 'kind' is {index.get('kind')!r}, expected {PARTS_KIND!r}")
    _flat_name(index_path, "name", index.get("name"))
    total = _size(index_path, "size", index.get("size"))
    _hex(index_path, "sha256", index.get("sha256"))
    parts = index.get("parts")
    if not isinstance(parts, list) or not all(isinstance(p, dict) for p in parts):
        raise PartsError(f"{index_path}: field 'parts' is not a list of objects")
    seen = set()
    for i, p in enumerate(parts):
        name = _flat_name(index_path, f"parts[{i}].name", p.get("name"))
        if name in seen or name == index_path.name:
            raise PartsError(f"{index_path}: field 'parts[{i}].name' is {name!r}, named twice")
        seen.add(name)
        _size(index_path, f"parts[{i}].size", p.get("size"))
        _hex(index_path, f"parts[{i}].sha256", p.get("sha256"))
    if sum(p["size"] for p in parts) != total:
        raise PartsError(
            f"{index_path}: field 'size' is {total}, but the parts' sizes sum to {sum(p['size'] for p in parts)}"
        )
    return index


def parts_of(index_path: str | Path) -> list[Path]:
    """The part files of the index, in order (an upload carries these and the index itself)."""
    index_path = Path(index_path)
    return [index_path.parent / p["name"] for p in read_index(index_path)["parts"]]


# ------------------------------------------------------------------------------------------- verify / join
def _checked_parts(index_path: Path, index: dict):
    """The bytes of each part of ``index`` in order, each checked against its record; ``PartsError`` otherwise."""
    n, where = len(index["parts"]), index_path.name
    for i, rec in enumerate(index["parts"]):
        path = index_path.parent / rec["name"]
        at = f"part {i + 1} of {n} in {where}"
        if not path.is_file():
            raise PartsError(f"{path}: missing ({n} parts in {where})")
        size = path.stat().st_size
        if size != rec["size"]:
            raise PartsError(f"{path}: {size} bytes, not the recorded {rec['size']} ({at})")
        data = path.read_bytes()
        if len(data) != rec["size"]:  # changed while being read
            raise PartsError(f"{path}: {len(data)} bytes, not the recorded {rec['size']} ({at})")
        h = _sha256(data)
        if h != rec["sha256"]:
            raise PartsError(f"{path}: sha256 {_short(h)} is not the recorded {_short(rec['sha256'])} ({at})")
        yield data


def _whole(index_path: Path) -> tuple[dict, bytes]:
    index = read_index(index_path)
    data = b"".join(_checked_parts(index_path, index))
    h = _sha256(data)
    if h != index["sha256"]:
        raise PartsError(
            f"{index_path}: field 'sha256': the joined parts hash to {_short(h)}, not the recorded "
            f"{_short(index['sha256'])}"
        )
    return index, data


def verify(index_path: str | Path) -> None:
    """Check the index, every part (present, size, sha256) and the whole hash; ``PartsError`` (one line) if not."""
    _whole(Path(index_path))


def join(index_path: str | Path, dest: str | Path) -> Path:
    """Write the artefact of the index to ``dest`` (a directory: ``dest/<name>``) atomically, after ``verify``'s
    checks; nothing is written when one fails. Returns the written path."""
    index_path, dest = Path(index_path), Path(dest)
    index, data = _whole(index_path)
    if dest.is_dir():
        dest = dest / index["name"]
    return atomic_write_bytes(dest, data)


# ------------------------------------------------------------------------------------------- bfloat16 storage
STAGE2_KIND = "chip.stage2"  # = chip.stages.stage2.CHECKPOINT_KIND (the runner imports no stage)
# EmpiricalNormalization statistics: a few hundred floats whose rounding error is amplified by 1 / std
KEEP_FLOAT32 = ("_mean", "_var", "_std")
BF16_FIELDS = ("student_state_dict", "prior_state_dict")  # the state dicts stored in bfloat16
DROPPED_FIELDS = (
    "optimizer_state_dict",
    "schema_version",
    "kind",
    "iteration",
    "config",
    "config_yaml",
    "content_sha256",
)  # training-only, or rewritten by save_checkpoint


def _kept(key: str, keep: tuple[str, ...]) -> bool:
    return any(key.endswith(k) for k in keep)


def to_bfloat16(state: dict, keep: tuple[str, ...] = KEEP_FLOAT32) -> dict:
    """``state`` (a state dict; nested dicts too) with its floating tensors in bfloat16, except keys ending in one
    of ``keep``; integer and bool tensors and non-tensors as they are."""
    out = {}
    for k, v in state.items():
        if isinstance(v, dict):
            out[k] = to_bfloat16(v, keep)
        elif torch.is_tensor(v) and v.is_floating_point() and not _kept(str(k), keep):
            out[k] = v.detach().to(torch.bfloat16)
        else:
            out[k] = v
    return out


def to_float32(state: dict) -> dict:
    """``state`` with its bfloat16 tensors cast back to float32 (nested dicts too); everything else as it is."""
    return {
        k: to_float32(v)
        if isinstance(v, dict)
        else v.to(torch.float32)
        if torch.is_tensor(v) and v.dtype == torch.bfloat16
        else v
        for k, v in state.items()
    }


def save_stage2_bf16(ckpt: dict, path: str | Path, keep: tuple[str, ...] = KEEP_FLOAT32) -> Path:
    """Save what Stage III reads of a loaded Stage-II checkpoint ``ckpt`` (student, prior, BPS, schemas, configs)
    with the student and prior weights in bfloat16 and no optimizer state, as a ``chip.stage2`` checkpoint
    (``weights_dtype: "bfloat16"``, same config and iteration)."""
    if ckpt.get("kind") != STAGE2_KIND:
        raise PartsError(f"save_stage2_bf16: field 'kind' is {ckpt.get('kind')!r}, expected {STAGE2_KIND!r}")
    missing = [f for f in BF16_FIELDS if f not in ckpt]
    if missing:
        raise PartsError(f"save_stage2_bf16: the Stage-II checkpoint lacks fields {missing}")
    state = {k: v for k, v in ckpt.items() if k not in DROPPED_FIELDS}
    state.update({f: to_bfloat16(ckpt[f], keep) for f in BF16_FIELDS}, weights_dtype="bfloat16")
    return save_checkpoint(path, state, ckpt["config"], STAGE2_KIND, int(ckpt["iteration"]))


def load_stage2_bf16(path: str | Path, map_location: str = "cpu") -> dict:
    """A Stage-II checkpoint (``load_checkpoint``: kind and content hash verified) with float32 weights; one saved
    by ``save_stage2_bf16`` is cast back (``weights_dtype`` then ``"float32"``), any other returned as it is."""
    ckpt = load_checkpoint(path, STAGE2_KIND, map_location=map_location)
    if ckpt.get("weights_dtype") == "bfloat16":
        ckpt.update({f: to_float32(ckpt[f]) for f in BF16_FIELDS}, weights_dtype="float32")
    return ckpt


__all__ = [
    "PartsError",
    "split",
    "join",
    "verify",
    "parts_of",
    "read_index",
    "to_bfloat16",
    "to_float32",
    "save_stage2_bf16",
    "load_stage2_bf16",
    "PART_BYTES",
]
