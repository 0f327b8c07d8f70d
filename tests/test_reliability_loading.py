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
    shallow.write_bytes(
        pickle.dumps(
            {
                "fps": 30.0,
                "root_pos": np.zeros((frames, 3)) + [0, 0, 0.8],
                "root_rot": np.tile([0.0, 0, 0, 1], (frames, 1)),
                "dof_pos": np.zeros((frames, 29)),
            }
        )
    )
    assert read_gmr(shallow, ClipMeta()).joint_pos.shape == (frames, 29)


# ------------------------------------------------------------------------------------------- §5: what loads
def _one_error_line(out) -> str:
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 1 and len(lines) == 1 and lines[0].startswith("error: "), out.stderr[-2000:]
    return lines[0]


def _with_nan(src: Path, dst: Path, kind: str, group: str) -> str:
    """``src`` re-saved (a fresh, matching content hash) with one weight of ``ckpt[group]`` NaN; its name."""
    import torch

    from chip.pipeline.state import META_KEYS
    from chip.utils.checkpoint import load_checkpoint, save_checkpoint
    from chip.utils.content_hash import CONTENT_HASH_KEY

    ckpt = load_checkpoint(src, kind)
    name = next(k for k, v in ckpt[group].items() if torch.is_tensor(v) and v.is_floating_point() and v.numel() > 1)
    ckpt[group][name] = ckpt[group][name].clone()
    ckpt[group][name].view(-1)[0] = float("nan")
    dst.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(
        dst,
        {k: v for k, v in ckpt.items() if k not in (*META_KEYS, CONTENT_HASH_KEY)},
        ckpt["config"],
        kind,
        ckpt["iteration"],
    )
    return f"{group}.{name}"


def test_non_finite_weights_are_refused_at_load_by_every_consumer(tmp_path):
    import torch

    from chip import REPO_ROOT
    from chip.policies import ExpertMixture
    from chip.utils.checkpoint import CheckpointError, load_checkpoint
    from tests.cli import run_script
    from tests.test_stage3_cli import tiny_stage2_checkpoint

    bad1 = tmp_path / "experts" / "trashcan" / "policy.pt"
    name1 = _with_nan(REPO_ROOT / "checkpoints" / "trashcan" / "policy.pt", bad1, "chip.stage1", "actor_state_dict")
    with pytest.raises(CheckpointError, match=rf"{bad1}: non-finite values \(NaN/inf\) in {name1}"):
        load_checkpoint(bad1, "chip.stage1")  # the hash matches: the check is the loader's own
    with pytest.raises(CheckpointError, match="non-finite"):  # Stage II's teachers
        ExpertMixture.from_dir(tmp_path / "experts", ("trashcan",), "cpu")
    s2 = tiny_stage2_checkpoint(tmp_path / "s2")
    bad2 = tmp_path / "s2bad" / "model_0.pt"
    name2 = _with_nan(s2, bad2, "chip.stage2", "prior_state_dict")
    cases = [
        (
            "eval.py",
            ["stage=1", "expert=trashcan", f"checkpoint={bad1}", "device=cpu", f"output={tmp_path / 'e1.json'}"],
            name1,
        ),
        ("export_onnx.py", [f"checkpoint={bad1}", f"output={tmp_path / 'p.onnx'}"], name1),
        ("inspect_skills.py", [f"checkpoint={bad2}", "render=false"], name2),
        (
            "train.py",
            [
                "stage=3",
                "task=navigation",
                f"prior_checkpoint={bad2}",
                "device=cpu",
                "num_envs=2",
                f"run_dir={tmp_path / 's3'}",
            ],
            name2,
        ),
    ]
    for script, args, name in cases:
        line = _one_error_line(run_script(script, *args, full_error=False))
        assert "non-finite values (NaN/inf) in " + name in line, (script, line)
    assert not (tmp_path / "p.onnx").exists() and not list((tmp_path / "s3").glob("model_*.pt"))
    assert torch.isfinite(load_checkpoint(s2, "chip.stage2")["prior_state_dict"][name2.split(".", 1)[1]]).all()


def test_stage2_eval_horizon_has_stage1s_bound(tmp_path):
    from tests.cli import run_script

    for field in ("horizon_s", "prior_horizon_s"):
        out = run_script("eval.py", "stage=2", f"checkpoint={tmp_path / 'm.pt'}", f"{field}=1e-9", full_error=False)
        assert f"field '{field}': expected a finite number >= 1.0, got 1e-09" in _one_error_line(out)


def test_a_stage2_checkpoint_whose_sizes_disagree_is_refused(tmp_path):
    import torch

    from chip.context import BPS, ContextSchema
    from chip.models.prior import InteractionPrior, PriorConfig
    from chip.models.student import StudentConfig, VQStudent
    from chip.models.vq import VQConfig
    from chip.stages.stage2 import save as save_stage2
    from chip.utils.checkpoint import CheckpointError, load_checkpoint
    from tests.cli import run_script
    from tests.test_stage3_cli import all_trained

    torch.manual_seed(0)
    schema = ContextSchema()
    student = VQStudent(
        StudentConfig(
            obs_dim=20, prop_dim=96, encoder_hidden=(16,), decoder_hidden=(16,), vq=VQConfig(n_codes=8, dim=4)
        )
    )
    prior = InteractionPrior(
        PriorConfig(
            prop_dim=96, history=2, n_codes=16, d_model=16, n_layers=1, n_heads=2, d_ff=32, tokenizer_hidden=16
        ),
        schema,
    )  # 16 codes over an 8-code codebook
    path = save_stage2(
        tmp_path / "model_0.pt",
        student,
        prior,
        BPS(),
        schema,
        {"proprio": {"terms": ["proprio"], "size": 96}},
        ["locomotion"],
        {"corpus": "none"},
        0,
        **all_trained(schema),
    )
    from chip.policies.skill import load_stage2_models

    with pytest.raises(CheckpointError, match="prior_config n_codes=16 .* codebook has 8 codes"):
        load_stage2_models(load_checkpoint(path, "chip.stage2"), "cpu")
    out = run_script(
        "train.py",
        "stage=3",
        "task=navigation",
        f"prior_checkpoint={path}",
        "device=cpu",
        "num_envs=2",
        f"run_dir={tmp_path / 'run'}",
        full_error=False,
    )
    assert "codebook has 8 codes" in _one_error_line(out)


def test_a_checkpoint_path_that_is_a_device_or_directory_says_what_it_is(tmp_path):
    from tests.cli import run_script

    for path, what in (("/dev/zero", "a character device"), (str(tmp_path), "a directory")):
        out = run_script(
            "eval.py",
            "stage=1",
            "expert=trashcan",
            f"checkpoint={path}",
            "device=cpu",
            f"output={tmp_path / 'e.json'}",
            full_error=False,
        )
        line = _one_error_line(out)
        assert f"checkpoint {path} is {what}, not a checkpoint file" in line and "does not exist" not in line
