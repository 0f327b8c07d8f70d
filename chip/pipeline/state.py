"""Compact resumable states and the packed per-step archives a GPU run brings back.

A full rsl-rl checkpoint (``model_<it>.pt``, ~11 MB) holds actor, critic, normalisers and the optimiser's
moments. The *compact state* keeps everything but the AdamW moments (``optimizer_state_dict["state"]``
emptied, its ``param_groups`` with the lr kept): ~3.7 MB, loadable by ``resume=`` unchanged (torch's
optimiser re-creates zero moments lazily; with the adaptive lr schedule the first update after a resume is
a fresh-Adam step, measured harmless). Only unfinished runs keep a state in the tracked tree (≤ 25 MB).

A step's archive ``<stage>_<name>.tar.gz`` holds flat files (``policy.pt``, ``state.pt``, ``eval.json``,
logs, TensorBoard events) and is written atomically, so a command killed mid-pack returns the previous one.
"""

from __future__ import annotations

import io
import tarfile
from pathlib import Path

from chip.utils.checkpoint import CheckpointError, atomic_write_bytes, load_checkpoint, save_checkpoint

META_KEYS = ("schema_version", "kind", "iteration", "config", "config_yaml")


def compact_state(src: str | Path, dst: str | Path, kind: str) -> Path:
    """Write ``src`` (a full training checkpoint of ``kind``) without the optimiser moments to ``dst``."""
    ckpt = load_checkpoint(src, kind)
    opt = ckpt.get("optimizer_state_dict")
    if not isinstance(opt, dict) or "param_groups" not in opt:
        raise CheckpointError(f"{src}: field 'optimizer_state_dict' missing: not a full training checkpoint")
    state = {k: v for k, v in ckpt.items() if k not in META_KEYS}
    state["optimizer_state_dict"] = {"state": {}, "param_groups": opt["param_groups"]}
    state["compact"] = True  # the optimiser moments were dropped (chip.pipeline.state)
    return save_checkpoint(dst, state, ckpt["config"], kind, ckpt["iteration"])


def compact_weights(src: str | Path, dst: str | Path, kind: str) -> Path:
    """``compact_state`` for a checkpoint with several optimisers (a baseline: PPO and the AMP discriminator):
    the moments of every ``*optimizer_state_dict`` dropped, their ``param_groups`` kept."""
    ckpt = load_checkpoint(src, kind)
    opts = [k for k in ckpt if k.endswith("optimizer_state_dict")]
    if not opts or not all(isinstance(ckpt[k], dict) and "param_groups" in ckpt[k] for k in opts):
        raise CheckpointError(f"{src}: no optimizer_state_dict with param_groups: not a full training checkpoint")
    state = {k: v for k, v in ckpt.items() if k not in META_KEYS}
    state.update({k: {"state": {}, "param_groups": ckpt[k]["param_groups"]} for k in opts}, compact=True)
    return save_checkpoint(dst, state, ckpt["config"], kind, ckpt["iteration"])


def checkpoint_iteration(path: str | Path, kind: str) -> int:
    return int(load_checkpoint(path, kind)["iteration"])


def archive_name(stage: int | str, name: str) -> str:
    """``stage1_hsi.tar.gz``, ``stage3_navigation.tar.gz``; a baseline: ``baseline_tokenhsi-navigation.tar.gz``."""
    return f"{stage}_{name}.tar.gz" if isinstance(stage, str) else f"stage{stage}_{name}.tar.gz"


def pack(out: str | Path, files: dict[str, Path]) -> Path:
    """Pack ``{member name: file}`` (flat names, missing files skipped) into the archive ``out``, atomically."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for member, path in sorted(files.items()):
            if "/" in member or member.startswith("."):
                raise ValueError(f"archive member names are flat and visible, got {member!r}")
            if Path(path).is_file():
                tar.add(str(path), arcname=member, recursive=False)
    return atomic_write_bytes(out, buf.getvalue())


def unpack(archive: str | Path, dest: str | Path) -> dict[str, Path]:
    """Extract a ``pack`` archive into ``dest``; refuses anything but flat regular files. Returns member → path."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    got = {}
    try:
        with tarfile.open(archive, mode="r:gz") as tar:
            for m in tar.getmembers():
                if not m.isfile() or "/" in m.name or m.name.startswith(".") or m.name in ("", ".."):
                    raise ValueError(f"{archive}: member {m.name!r} is not a flat regular file")
                data = tar.extractfile(m).read()
                got[m.name] = atomic_write_bytes(dest / m.name, data)
    except (tarfile.TarError, EOFError, OSError) as e:
        raise ValueError(f"{archive}: not a readable pipeline archive ({e})") from e
    return got
