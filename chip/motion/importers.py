"""Importers of G1-retargeted motion formats into ``MotionClip`` (resampled to 50 Hz).

Formats (``FORMATS``):

- ``beyondmimic``: mjlab / BeyondMimic / holosoma whole-body-tracking ``.npz``: ``fps``, ``joint_pos`` (T, 29)
  or the full qpos (T, 36) = root xyz, root wxyz, 29 joints; ``body_pos_w`` (T, B, 3), ``body_quat_w``
  (T, B, 4) wxyz; optional ``joint_names``, ``body_names``, ``object_pos_w`` (T, 3) or (T, O, 3),
  ``object_quat_w`` (T, 4) or (T, O, 4) wxyz. With 29-D ``joint_pos`` the root is the body named ``pelvis``
  (or the first body when there are no ``body_names``). Body poses are otherwise ignored (recomputed by FK).
- ``omniretarget``: ``.npz`` with ``qpos`` (T, 36 + 7 O): root xyz, root wxyz, 29 joints, then per object
  xyz + wxyz; ``fps`` from the file or the ``fps`` argument.
- ``gmr``: GMR pickle dict: ``fps``, ``root_pos`` (T, 3), ``root_rot`` (T, 4) **xyzw**, ``dof_pos`` (T, 29).
  Read with a restricted unpickler (numpy arrays and builtins only).
- ``unitree_csv``: LAFAN1-style csv without header, 36 columns per row: root xyz, quaternion **xyzw**,
  29 joint angles; 30 fps unless ``fps`` is given.

Joints are assumed in Unitree order (``JOINT_NAMES``) unless the file names them or ``ClipMeta.joint_order``
says ``isaaclab``; a beyondmimic file with ``body_names`` is also checked by FK against its ``body_pos_w``
(a wrong joint order raises). Quaternions must be unit
within ``IMPORT_QUAT_TOL`` (then renormalised). Every problem raises ``MotionFormatError`` naming the file, the
field and what was expected; any other decode error of a file is converted to one at this boundary.

Bounds: the source frame rate must lie in ``SOURCE_FPS_RANGE`` (a resample factor of at most 20 either way),
and the 50 Hz output must have at least ``MIN_FRAMES`` (2) frames. ``--object-asset`` ids must be registered
(``chip.assets.objects.OBJECT_ASSETS``) and ``--scene-id`` must be a valid room id (``chip.assets.scenes``).
"""

from __future__ import annotations

import csv
import pickle
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from chip.motion.clip import (
    MIN_FRAMES,
    MotionClip,
    MotionFormatError,
    _reason,
    check_unit_quats,
    joint_permutation,
    read_npz,
)
from chip.motion.kinematics import fk_batched
from chip.motion.resample import TARGET_FPS, resample_clip
from chip.robot.g1 import BODY_NAMES, JOINT_NAMES, NUM_JOINTS

IMPORT_QUAT_TOL = 1e-2  # source files often store float32 / rounded quaternions
BODY_CHECK_TOL = 0.05  # m, median FK-vs-file body position error above which the joint order is rejected
BODY_CHECK_FRAMES = 50  # frames (evenly spaced) used for that check
# IsaacLab's breadth-first order of the G1 29-DoF joints (BeyondMimic / IsaacLab exports without joint_names).
ISAACLAB_JOINT_ORDER: tuple[str, ...] = tuple(
    f"{side}_{j}_joint" if side else f"waist_{j}_joint"
    for group in (
        [("left", "hip_pitch"), ("right", "hip_pitch"), ("", "yaw")],
        [("left", "hip_roll"), ("right", "hip_roll"), ("", "roll")],
        [("left", "hip_yaw"), ("right", "hip_yaw"), ("", "pitch")],
        [("left", "knee"), ("right", "knee")],
        [("left", "shoulder_pitch"), ("right", "shoulder_pitch")],
        [("left", "ankle_pitch"), ("right", "ankle_pitch")],
        [("left", "shoulder_roll"), ("right", "shoulder_roll")],
        [("left", "ankle_roll"), ("right", "ankle_roll")],
        [("left", "shoulder_yaw"), ("right", "shoulder_yaw")],
        [("left", "elbow"), ("right", "elbow")],
        [("left", "wrist_roll"), ("right", "wrist_roll")],
        [("left", "wrist_pitch"), ("right", "wrist_pitch")],
        [("left", "wrist_yaw"), ("right", "wrist_yaw")],
    )
    for side, j in group
)
JOINT_ORDERS = {"unitree": JOINT_NAMES, "isaaclab": ISAACLAB_JOINT_ORDER}
UNITREE_CSV_FPS = 30.0
SOURCE_FPS_RANGE = (TARGET_FPS / 20.0, TARGET_FPS * 20.0)  # 2.5 .. 1000 Hz: resample factor within 20x
QPOS_DIM = 7 + NUM_JOINTS  # 36


@dataclass
class ClipMeta:
    """Metadata the source formats do not carry (set from the command line)."""

    category: str = "locomotion"
    object_assets: tuple[str, ...] = ()  # one asset id per object track; default "object"
    scene_id: str = ""
    text: str = ""
    source: str = ""
    license: str = ""
    name: str = ""  # "" = file stem
    fps: float | None = None  # overrides / supplies the source frame rate
    joint_order: str = "unitree"  # column order of files without joint_names: a key of JOINT_ORDERS


@dataclass
class RawMotion:
    """What a format reader extracts before validation into a clip."""

    fps: float
    root_pos: np.ndarray  # (T, 3)
    root_quat: np.ndarray  # (T, 4) wxyz
    joint_pos: np.ndarray  # (T, 29), columns named by joint_names
    joint_names: tuple[str, ...] | None = None  # None: the file does not name them (ClipMeta.joint_order)
    object_pos: np.ndarray | None = None  # (O, T, 3)
    object_quat: np.ndarray | None = None  # (O, T, 4) wxyz
    body_names: tuple[str, ...] | None = None  # bodies the file stores (used only to check the joint order)
    body_pos: np.ndarray | None = None  # (T, B, 3) world positions from the file


# ---------------------------------------------------------------------------------------------- field checks
def _require(path: Path, data, name: str):
    if name not in data:
        have = sorted(data.keys()) if hasattr(data, "keys") else []
        raise MotionFormatError(path, name, f"required field is missing (file has {have})")
    return data[name]


def _numeric(path: Path, name: str, value, ndim: int, last: int | None = None) -> np.ndarray:
    """``value`` as a finite float64 array with ``ndim`` dims and last dim ``last``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise MotionFormatError(path, name, f"expected a numeric array, got {type(value).__name__}") from e
    if arr.ndim != ndim or (last is not None and arr.shape[-1] != last):
        want = f"{ndim}-D" + (f" with last dimension {last}" if last is not None else "")
        raise MotionFormatError(path, name, f"expected a {want} array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        idx = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise MotionFormatError(path, name, f"expected finite values, found NaN/Inf at index {idx}")
    return arr


def _fps(path: Path, value, override: float | None) -> float:
    if override is not None:
        value = override
    if value is None:
        raise MotionFormatError(path, "fps", "frame rate missing from the file; pass it explicitly (--fps)")
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        arr = np.array([np.nan, np.nan])
    lo, hi = SOURCE_FPS_RANGE
    if arr.size != 1 or not np.isfinite(arr[0]) or not lo <= arr[0] <= hi:
        raise MotionFormatError(path, "fps", f"expected one frame rate > 0, within [{lo:g}, {hi:g}] Hz, got {value!r}")
    return float(arr[0])


def _quats(path: Path, name: str, q: np.ndarray, xyzw: bool = False) -> np.ndarray:
    """Unit-checked wxyz quaternions from a (..., 4) array stored as wxyz or xyzw."""
    q = np.roll(q, 1, axis=-1) if xyzw else q
    order = "xyzw" if xyzw else "wxyz"
    try:
        return check_unit_quats(path, name, q, tol=IMPORT_QUAT_TOL)
    except MotionFormatError as e:
        raise MotionFormatError(path, name, e.expected.replace("(wxyz)", f"(stored {order})")) from None


def _joints(path: Path, name: str, value) -> np.ndarray:
    arr = _numeric(path, name, value, 2)
    if arr.shape[1] != NUM_JOINTS:
        raise MotionFormatError(path, name, f"expected {NUM_JOINTS} G1 joint columns, got {arr.shape[1]}")
    return arr


def _same_length(path: Path, **arrays: np.ndarray) -> None:
    lengths = {k: len(v) for k, v in arrays.items()}
    if len(set(lengths.values())) > 1:
        raise MotionFormatError(path, ",".join(lengths), f"expected the same number of frames, got {lengths}")


def _names(path: Path, name: str, value) -> tuple[str, ...]:
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.dtype.kind not in "USO":
        raise MotionFormatError(path, name, f"expected a 1-D array of strings, got {arr.dtype} {arr.shape}")
    return tuple(str(s) for s in arr.tolist())


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    return read_npz(path, "a readable .npz without pickled objects")


# ---------------------------------------------------------------------------------------------- readers
def read_beyondmimic(path: Path, meta: ClipMeta) -> RawMotion:
    """mjlab / BeyondMimic / holosoma motion npz (see module docstring)."""
    data = _load_npz(path)
    fps = _fps(path, data.get("fps"), meta.fps)
    jp = _numeric(path, "joint_pos", _require(path, data, "joint_pos"), 2)
    names = _names(path, "joint_names", data["joint_names"]) if "joint_names" in data else None
    bodies = _names(path, "body_names", data["body_names"]) if "body_names" in data else None
    if jp.shape[1] == QPOS_DIM:
        root_pos, root_quat, jp = jp[:, :3], _quats(path, "joint_pos[:, 3:7]", jp[:, 3:7]), jp[:, 7:]
    elif jp.shape[1] == NUM_JOINTS:
        body_pos = _numeric(path, "body_pos_w", _require(path, data, "body_pos_w"), 3, 3)
        body_quat = _numeric(path, "body_quat_w", _require(path, data, "body_quat_w"), 3, 4)
        root = 0
        if bodies is not None:
            if "pelvis" not in bodies:
                raise MotionFormatError(path, "body_names", f"expected a body named 'pelvis', got {list(bodies)}")
            root = bodies.index("pelvis")
        if body_pos.shape[1] <= root or body_quat.shape[1] <= root:
            raise MotionFormatError(path, "body_pos_w", f"expected at least {root + 1} bodies, got {body_pos.shape}")
        _same_length(path, joint_pos=jp, body_pos_w=body_pos, body_quat_w=body_quat)
        root_pos, root_quat = body_pos[:, root], _quats(path, "body_quat_w", body_quat[:, root])
    else:
        raise MotionFormatError(
            path, "joint_pos", f"expected {NUM_JOINTS} joint columns or a {QPOS_DIM}-D qpos, got {jp.shape[1]}"
        )
    obj_pos = obj_quat = None
    if "object_pos_w" in data or "object_quat_w" in data:
        obj_pos = np.asarray(_require(path, data, "object_pos_w"))
        obj_quat = np.asarray(_require(path, data, "object_quat_w"))
        obj_pos = obj_pos[:, None] if obj_pos.ndim == 2 else obj_pos
        obj_quat = obj_quat[:, None] if obj_quat.ndim == 2 else obj_quat
        obj_pos = _numeric(path, "object_pos_w", obj_pos, 3, 3).transpose(1, 0, 2)  # (O, T, 3)
        obj_quat = _quats(path, "object_quat_w", _numeric(path, "object_quat_w", obj_quat, 3, 4)).transpose(1, 0, 2)
        _same_length(path, joint_pos=jp, object_pos_w=obj_pos[0], object_quat_w=obj_quat[0])
    body_pos = None
    if bodies is not None and "body_pos_w" in data:
        body_pos = _numeric(path, "body_pos_w", data["body_pos_w"], 3, 3)
        if body_pos.shape[:2] != (len(jp), len(bodies)):
            raise MotionFormatError(path, "body_pos_w", f"expected shape ({len(jp)}, {len(bodies)}, 3), got {body_pos.shape}")
    return RawMotion(fps, root_pos, root_quat, jp, names, obj_pos, obj_quat, bodies, body_pos)


def read_omniretarget(path: Path, meta: ClipMeta) -> RawMotion:
    """OmniRetarget npz: ``qpos`` rows = root xyz, root wxyz, 29 joints, then xyz + wxyz per object."""
    data = _load_npz(path)
    qpos = _numeric(path, "qpos", _require(path, data, "qpos"), 2)
    extra = qpos.shape[1] - QPOS_DIM
    if extra < 0 or extra % 7:
        raise MotionFormatError(
            path, "qpos", f"expected {QPOS_DIM} + 7 * num_objects columns (root 7, 29 joints, objects), got {qpos.shape[1]}"
        )
    fps = _fps(path, data.get("fps"), meta.fps)
    obj = qpos[:, QPOS_DIM:].reshape(len(qpos), extra // 7, 7).transpose(1, 0, 2)  # (O, T, 7)
    return RawMotion(
        fps=fps,
        root_pos=qpos[:, :3],
        root_quat=_quats(path, "qpos[:, 3:7]", qpos[:, 3:7]),
        joint_pos=qpos[:, 7:QPOS_DIM],
        object_pos=obj[..., :3],
        object_quat=_quats(path, "qpos[:, 39:43] (object quaternion)", obj[..., 3:]),
    )


class _ArrayUnpickler(pickle.Unpickler):
    """Unpickles dicts of numpy arrays and plain Python values only (no arbitrary code)."""

    ALLOWED = {
        ("numpy", "ndarray"), ("numpy", "dtype"),
        ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
        ("builtins", "list"), ("builtins", "dict"), ("builtins", "tuple"), ("builtins", "float"),
        ("collections", "OrderedDict"), ("_codecs", "encode"),
    }  # fmt: skip

    def find_class(self, module: str, name: str):
        if (module, name) not in self.ALLOWED:
            raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name} (only numpy arrays allowed)")
        return super().find_class(module, name)


def read_gmr(path: Path, meta: ClipMeta) -> RawMotion:
    """GMR pickle: ``fps``, ``root_pos`` (T, 3), ``root_rot`` (T, 4) xyzw, ``dof_pos`` (T, 29)."""
    try:
        with open(path, "rb") as f:
            data = _ArrayUnpickler(f).load()
    except Exception as e:  # noqa: BLE001 - refused globals, truncation, UnicodeDecodeError, ...
        raise MotionFormatError(path, "<file>", f"expected a GMR pickle of numpy arrays ({_reason(e)})") from e
    if not isinstance(data, dict):
        raise MotionFormatError(path, "<file>", f"expected a dict, got {type(data).__name__}")
    fps = _fps(path, data.get("fps"), meta.fps)
    root_pos = _numeric(path, "root_pos", _require(path, data, "root_pos"), 2, 3)
    root_rot = _numeric(path, "root_rot", _require(path, data, "root_rot"), 2, 4)
    dof = _joints(path, "dof_pos", _require(path, data, "dof_pos"))
    _same_length(path, root_pos=root_pos, root_rot=root_rot, dof_pos=dof)
    return RawMotion(fps, root_pos, _quats(path, "root_rot", root_rot, xyzw=True), dof)


def read_unitree_csv(path: Path, meta: ClipMeta) -> RawMotion:
    """LAFAN1-style csv (no header): root xyz, quaternion xyzw, 29 joints per row; 30 fps by default."""
    try:
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError) as e:
        raise MotionFormatError(path, "<file>", f"expected a readable csv ({e})") from e
    if not rows:
        raise MotionFormatError(path, "<rows>", "expected at least one row, the file is empty")
    widths = {len(r) for r in rows}
    if widths != {QPOS_DIM}:
        raise MotionFormatError(
            path, "<columns>", f"expected {QPOS_DIM} columns per row (xyz, quat xyzw, 29 joints), got {sorted(widths)}"
        )
    try:
        arr = np.array(rows, dtype=np.float64)
    except ValueError as e:
        raise MotionFormatError(path, "<values>", f"expected numbers only, no header row ({e})") from e
    arr = _numeric(path, "<values>", arr, 2, QPOS_DIM)
    fps = _fps(path, UNITREE_CSV_FPS, meta.fps)
    return RawMotion(fps, arr[:, :3], _quats(path, "columns 3:7 (quat xyzw)", arr[:, 3:7], xyzw=True), arr[:, 7:])


READERS: dict[str, Callable[[Path, ClipMeta], RawMotion]] = {
    "beyondmimic": read_beyondmimic,
    "omniretarget": read_omniretarget,
    "gmr": read_gmr,
    "unitree_csv": read_unitree_csv,
}
FORMATS = tuple(READERS)
EXTENSIONS = {"beyondmimic": (".npz",), "omniretarget": (".npz",), "gmr": (".pkl", ".pickle"), "unitree_csv": (".csv",)}


# ---------------------------------------------------------------------------------------------- assembly
def to_clip(path: Path, raw: RawMotion, meta: ClipMeta, fps: float = TARGET_FPS) -> MotionClip:
    """Validate ``raw`` into a clip in ``JOINT_NAMES`` order and resample it to ``fps``."""
    _same_length(path, root_pos=raw.root_pos, root_quat=raw.root_quat, joint_pos=raw.joint_pos)
    if meta.joint_order not in JOINT_ORDERS:
        raise ValueError(f"joint_order {meta.joint_order!r}: expected one of {list(JOINT_ORDERS)}")
    names = raw.joint_names if raw.joint_names is not None else JOINT_ORDERS[meta.joint_order]
    perm = joint_permutation(str(path), tuple(names))
    if raw.joint_pos.shape[1] != NUM_JOINTS:
        raise MotionFormatError(path, "joint_pos", f"expected {NUM_JOINTS} joint columns, got {raw.joint_pos.shape[1]}")
    if raw.body_pos is not None:
        what = "joint_names" if raw.joint_names is not None else f"{meta.joint_order} joint order"
        check_against_bodies(path, raw.root_pos, raw.root_quat, raw.joint_pos[:, perm], raw.body_names, raw.body_pos, what)
    num_obj = 0 if raw.object_pos is None else raw.object_pos.shape[0]
    assets = tuple(meta.object_assets) or ("object",) * num_obj
    if len(assets) != num_obj:
        raise MotionFormatError(path, "object_assets", f"expected {num_obj} asset ids (one per object track), got {list(assets)}")
    clip = MotionClip(
        fps=raw.fps,
        root_pos=raw.root_pos,
        root_quat=raw.root_quat,
        joint_pos=raw.joint_pos[:, perm],
        object_names=tuple(f"{a}_{i}" for i, a in enumerate(assets)),
        object_assets=assets,
        object_pos=raw.object_pos,
        object_quat=raw.object_quat,
        category=meta.category,
        scene_id=meta.scene_id,
        text=meta.text,
        source=meta.source,
        license=meta.license,
        name=meta.name or path.stem,
        origin=str(path),
    )
    out = resample_clip(clip, fps)
    if out.num_frames < MIN_FRAMES:
        raise MotionFormatError(path, "fps", f"expected at least {MIN_FRAMES} frames at {fps:g} Hz, got "
                                f"{out.num_frames} from {clip.num_frames} frames at {clip.fps:g} Hz (too short)")  # fmt: skip
    return out


def check_against_bodies(
    path: Path, root_pos, root_quat, joint_pos, body_names, body_pos, what: str = "joint order"
) -> float:
    """Raise unless FK of the joints (JOINT_NAMES order) lands on the file's bodies; returns the median error (m).

    Catches a wrong joint order (e.g. IsaacLab order read as Unitree order); bodies are matched by name.
    """
    shared = [b for b in body_names if b in BODY_NAMES]
    if not shared:
        return 0.0
    frames = np.unique(np.linspace(0, len(root_pos) - 1, min(BODY_CHECK_FRAMES, len(root_pos))).astype(int))
    fk_pos, _ = fk_batched(np.concatenate([root_pos, root_quat, joint_pos], axis=1)[frames])  # (F, 30, 3)
    ours = fk_pos[:, [BODY_NAMES.index(b) for b in shared]]
    theirs = body_pos[frames][:, [body_names.index(b) for b in shared]]
    err = float(np.median(np.linalg.norm(ours - theirs, axis=-1)))
    if err > BODY_CHECK_TOL:
        raise MotionFormatError(
            path, "joint_pos", f"joints read with the {what} do not reproduce body_pos_w (median FK error {err:.3f} m "
            f"> {BODY_CHECK_TOL} m); pass the right joint order (--joint-order {'/'.join(JOINT_ORDERS)})",
        )  # fmt: skip
    return err


def import_file(path: str | Path, fmt: str, meta: ClipMeta | None = None) -> MotionClip:
    """Read one file of format ``fmt`` (see ``FORMATS``) into a validated 50 Hz clip."""
    if fmt not in READERS:
        raise ValueError(f"unknown motion format {fmt!r}; expected one of {list(FORMATS)}")
    path, meta = Path(path), meta or ClipMeta()
    if not path.is_file():
        raise MotionFormatError(path, "<file>", "expected an existing file")
    try:
        return to_clip(path, READERS[fmt](path, meta), meta)
    except MotionFormatError:
        raise
    except Exception as e:  # noqa: BLE001 - an unforeseen decode problem still names the file
        raise MotionFormatError(path, "<file>", f"expected a valid {fmt} file ({_reason(e)})") from e


def validate_meta(meta: ClipMeta) -> None:
    """Raise ``ValueError`` for unregistered object assets, a bad scene id or an unknown joint order."""
    from chip.assets.objects import OBJECT_ASSETS
    from chip.assets.scenes import get_scene

    bad = [a for a in meta.object_assets if a not in OBJECT_ASSETS]
    if bad:
        raise ValueError(f"--object-asset {bad}: unknown object asset id; valid ids: {sorted(OBJECT_ASSETS)}")
    if meta.scene_id:
        try:
            get_scene(meta.scene_id)
        except KeyError as e:
            raise ValueError(f"--scene-id: {e.args[0]}") from None
    if meta.joint_order not in JOINT_ORDERS:
        raise ValueError(f"--joint-order {meta.joint_order!r}: expected one of {list(JOINT_ORDERS)}")


def import_path(
    src: str | Path, dst: str | Path, fmt: str, meta: ClipMeta | None = None, progress: bool = True
) -> tuple[list[Path], dict[Path, str]]:
    """Import a file to ``dst`` (.npz), or every ``fmt`` file under directory ``src`` into directory ``dst``.

    Returns (written clip paths, {bad input file: error message}); bad files are reported, the rest converted.
    Refuses (``ValueError``) an output that would overwrite an input, and an existing directory as the
    output of a file input. Stale ``.*.tmp`` files of killed writes in ``dst`` are removed first.
    """
    from chip.utils.checkpoint import clean_stale_tmp

    src, dst, meta = Path(src), Path(dst), meta or ClipMeta()
    validate_meta(meta)
    if src.is_file():
        out = dst if dst.suffix == ".npz" else dst.with_name(dst.name + ".npz")
        if dst.is_dir():
            raise ValueError(f"output {dst} is an existing directory; a file input needs an output .npz path")
        if out.resolve() == src.resolve():
            raise ValueError(f"output {out} is the input file; choose another output path")
        clean_stale_tmp(out.parent)
        return [import_file(src, fmt, meta).save(out)], {}
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no such file or directory")
    if dst.exists() and not dst.is_dir():
        raise ValueError(f"output {dst} is an existing file; a directory input needs an output directory")
    files = sorted(p for p in src.rglob("*") if p.is_file() and p.suffix.lower() in EXTENSIONS[fmt])
    inputs = {p.resolve() for p in files}
    clash = [p for p in files if (dst / p.relative_to(src).with_suffix(".npz")).resolve() in inputs]
    if clash:
        raise ValueError(f"output {dst} would overwrite input files (e.g. {clash[0]}); choose another output directory")
    clean_stale_tmp(dst, recursive=True)
    written, failed = [], {}
    for path in tqdm(files, desc=f"import {fmt}", unit="file", disable=not progress):
        try:
            clip = import_file(path, fmt, replace(meta, name=""))  # each clip named after its file
            written.append(clip.save(dst / path.relative_to(src).with_suffix(".npz")))
        except MotionFormatError as e:
            failed[path] = str(e)
    return written, failed
