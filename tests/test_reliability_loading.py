"""Issue 29 §4 and §5: small files cannot cost large amounts of memory or time; what loads is checked.

Clip files: only the format's fields are read, each within a size bound; GMR pickles: shared nodes stay shared,
nesting is bounded."""

from __future__ import annotations

import pickle
import signal
import time
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from chip.motion.clip import MotionClip, MotionFormatError, peek_category
from chip.motion.importers import ClipMeta, load_gmr_pickle, read_gmr
from chip.motion.synthetic import synthetic_clip


def _add_member(path: Path, name: str, shape: tuple[int, ...], dtype: str = "<f4", fill: bytes = b"\0") -> None:
    """Append ``name.npy`` of ``shape`` to the npz ``path``, streamed (deflated), never held in memory."""
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    nbytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
    chunk = fill * (1 << 20)
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, header)
            for start in range(0, nbytes, len(chunk)):
                f.write(chunk[: min(len(chunk), nbytes - start)])


def test_an_unused_large_field_is_never_read(tmp_path):
    path = synthetic_clip("trashcan", duration_s=0.4).save(tmp_path / "clip.npz")
    _add_member(path, "junk", (64 << 20,))  # 256 MiB of float32 zeros, ~250 KB on disk
    assert path.stat().st_size < 2 << 20
    tracemalloc.start()
    try:
        clip = MotionClip.load(path)
        assert peek_category(path) == "trashcan"
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert clip.num_frames >= 2 and peak < 32 << 20, f"peak {peak / 2**20:.0f} MiB"


def test_a_named_field_over_its_bound_is_refused_before_reading(tmp_path):
    path = synthetic_clip("trashcan", duration_s=0.4).save(tmp_path / "clip.npz")
    with zipfile.ZipFile(path) as zf:  # rebuild without 'text', then add a 4 MiB one
        members = {n: zf.read(n) for n in zf.namelist() if n != "text.npy"}
    with zipfile.ZipFile(path, "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    _add_member(path, "text", (1 << 20,), "<U1", b"a\0\0\0")
    with pytest.raises(MotionFormatError, match=r"field 'text'.*expected at most 1048576 bytes, the file declares"):
        MotionClip.load(path)


def _alarm(seconds: int):
    def fail(signum, frame):
        raise TimeoutError(f"took more than {seconds} s")

    signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)


def test_gmr_shared_nodes_stay_shared_and_depth_is_bounded(tmp_path):
    arr = np.zeros(3, dtype=np.float32)
    wide = arr
    for _ in range(4):  # 100**4 = 1e8 paths through 400 nodes
        wide = [wide] * 100
    blob = pickle.dumps({"fps": 30.0, "x": wide})
    assert len(blob) < 10_000
    _alarm(10)
    try:
        t0 = time.time()
        out = load_gmr_pickle(__import__("io").BytesIO(blob))
        took = time.time() - t0
    finally:
        signal.alarm(0)
    assert took < 2.0 and out["x"][0] is out["x"][1] and out["x"][0][0][0][0] is out["x"][99][99][99][99]

    deep = []
    for _ in range(22):  # the file: l = [l, l] x 22
        deep = [deep, deep]
    path = tmp_path / "deep.pkl"
    path.write_bytes(pickle.dumps({"fps": 30.0, "root_pos": deep}))
    t0 = time.time()
    with pytest.raises(MotionFormatError, match="nested deeper than 8"):
        read_gmr(path, ClipMeta())
    assert time.time() - t0 < 2.0
    shallow = tmp_path / "ok.pkl"  # a real file's depth (a dict of arrays) still loads
    frames = 20
    shallow.write_bytes(pickle.dumps({"fps": 30.0, "root_pos": np.zeros((frames, 3)) + [0, 0, 0.8],
                                      "root_rot": np.tile([0.0, 0, 0, 1], (frames, 1)),
                                      "dof_pos": np.zeros((frames, 29))}))  # fmt: skip
    assert read_gmr(shallow, ClipMeta()).joint_pos.shape == (frames, 29)
