"""Importers of G1-retargeted motion formats into ``MotionClip`` (resampled to 50 Hz).

Formats (``FORMATS``):

- ``beyondmimic``: mjlab / BeyondMimic / holosoma whole-body-tracking ``.npz``: ``fps``, ``joint_pos`` (T, 29)
  or the full qpos (T, 36) = root xyz, root wxyz, 29 joints; ``body_pos_w`` (T, B, 3), ``body_quat_w``
  (T, B, 4) wxyz; optional ``joint_names``, ``body_names``, ``object_pos_w`` (T, 3) or (T, O, 3),
  ``object_quat_w`` (T, 4) or (T, O, 4) wxyz. With 29-D ``joint_pos`` the root is the body named ``pelvis``
  (or the first body when there are no ``body_names``). ``body_pos_w`` is checked against FK of the joints:
  by name when ``body_names`` are given; without them its columns must match one known body order
  (``BODY_ORDERS``: MuJoCo tree order or PhysX/IsaacLab breadth-first order, mjlab #777), else the file is
  refused. Body poses are otherwise ignored (recomputed by FK).
- ``omniretarget``: ``.npz`` with ``qpos`` (T, 36 + 7 O): root xyz, root wxyz, 29 joints, then per object
  xyz + wxyz; ``fps`` from the file or the ``fps`` argument.
- ``gmr``: GMR pickle dict: ``fps``, ``root_pos`` (T, 3), ``root_rot`` (T, 4) **xyzw**, ``dof_pos`` (T, 29).
  Read with a restricted unpickler: numeric numpy arrays (``SAFE_DTYPES``) and plain values only; no
  numpy callable is handed to the pickle (a crafted dtype state would let it build object arrays over raw bytes).
- ``unitree_csv``: LAFAN1-style csv without header, 36 columns per row: root xyz, quaternion **xyzw**,
  29 joint angles; 30 fps unless ``fps`` is given.

Joints are assumed in Unitree order (``JOINT_NAMES``) unless the file names them or ``ClipMeta.joint_order``
says ``isaaclab``; a beyondmimic file's ``body_pos_w`` is also checked by FK (a wrong joint or body
order raises). Quaternions must be unit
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
# Each G1 joint moves the body after it in MuJoCo tree order (JOINT_NAMES[i] -> BODY_NAMES[i + 1]), so the
# PhysX/IsaacLab body order is the pelvis then the bodies of ISAACLAB_JOINT_ORDER (breadth-first).
JOINT_BODY: dict[str, str] = dict(zip(JOINT_NAMES, BODY_NAMES[1:]))
ISAACLAB_BODY_ORDER: tuple[str, ...] = (BODY_NAMES[0], *(JOINT_BODY[j] for j in ISAACLAB_JOINT_ORDER))
BODY_ORDERS = {"mujoco": BODY_NAMES, "isaaclab": ISAACLAB_BODY_ORDER}  # orders of unnamed body_pos_w columns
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
    if "body_pos_w" in data:  # checked against FK of the joints in to_clip (order by name, or established)
        body_pos = _numeric(path, "body_pos_w", data["body_pos_w"], 3, 3)
        want = (len(jp), len(bodies) if bodies is not None else body_pos.shape[1])
        if body_pos.shape[:2] != want:
            raise MotionFormatError(
                path, "body_pos_w", f"expected shape ({want[0]}, {want[1]}, 3), got {body_pos.shape}"
            )
    return RawMotion(fps, root_pos, root_quat, jp, names, obj_pos, obj_quat, bodies, body_pos)


def read_omniretarget(path: Path, meta: ClipMeta) -> RawMotion:
    """OmniRetarget npz: ``qpos`` rows = root xyz, root wxyz, 29 joints, then xyz + wxyz per object."""
    data = _load_npz(path)
    qpos = _numeric(path, "qpos", _require(path, data, "qpos"), 2)
    extra = qpos.shape[1] - QPOS_DIM
    if extra < 0 or extra % 7:
        raise MotionFormatError(
            path,
            "qpos",
            f"expected {QPOS_DIM} + 7 * num_objects columns (root 7, 29 joints, objects), got {qpos.shape[1]}",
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


# GMR pickles hold dicts of plain numeric arrays. The unpickler below hands the pickle none of numpy's own
# callables: ``numpy.dtype`` with a crafted state can declare object fields over raw bytes and
# ``ndarray.__setstate__`` then reads attacker bytes as object pointers (a segfault, or worse). Each numpy
# global resolves to a small builder that accepts only a plain numeric dtype (``SAFE_DTYPES``) and builds the
# array itself with ``np.frombuffer`` from bytes of exactly the declared size.
SAFE_DTYPES = frozenset(
    f"{k}{n}" for k, sizes in (("b", (1,)), ("i", (1, 2, 4, 8)), ("u", (1, 2, 4, 8)), ("f", (2, 4, 8))) for n in sizes
)
MAX_PICKLE_DEPTH = 8  # nesting of dicts/lists in a GMR pickle (real files: a dict of arrays, depth 2)


class _DTypeSpec:
    """What the pickle's ``numpy.dtype(name, align, copy)`` builds: a checked numeric dtype."""

    def __init__(self, name="", align=False, copy=True, *rest):
        if not isinstance(name, str) or name not in SAFE_DTYPES or rest:
            raise pickle.UnpicklingError(f"refusing dtype {name!r} (only numeric dtypes {sorted(SAFE_DTYPES)})")
        self.dtype = np.dtype(name)

    def __setstate__(self, state):
        """Accepts only a plain dtype's state: (version, byte order, no sub-array/names/fields, sizes -1, flags 0)."""
        ok = (
            isinstance(state, tuple)
            and len(state) in (8, 9)
            and state[0] in (3, 4)
            and state[1] in ("<", ">", "|", "=")
        )
        if not ok or state[2:5] != (None, None, None) or state[5:8] != (-1, -1, 0):
            raise pickle.UnpicklingError(f"refusing dtype state {state!r} (structured, object or sub-array dtype)")
        if state[1] in "<>":
            self.dtype = self.dtype.newbyteorder(state[1])


def _checked_array(buf, spec, shape, fortran=False) -> np.ndarray:
    if not isinstance(spec, _DTypeSpec):
        raise pickle.UnpicklingError(f"refusing array dtype {type(spec).__name__} (only numeric dtypes)")
    if not isinstance(shape, tuple) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
    ):
        raise pickle.UnpicklingError(f"refusing array shape {shape!r}")
    if not isinstance(buf, (bytes, bytearray)) or len(buf) != int(np.prod(shape, dtype=np.int64)) * spec.dtype.itemsize:
        raise pickle.UnpicklingError(
            f"refusing array data ({type(buf).__name__}) that does not match shape {shape} of {spec.dtype}"
        )
    return np.frombuffer(bytes(buf), dtype=spec.dtype).reshape(shape, order="F" if fortran else "C").copy()


class _ArraySpec:
    """What ``numpy...._reconstruct(ndarray, (0,), b'b')`` builds; BUILD then passes the array's state."""

    def __init__(self, cls=None, shape=(0,), typecode=b"b"):
        if cls is not _NDARRAY or shape != (0,) or typecode not in (b"b", "b"):
            raise pickle.UnpicklingError("refusing a non-ndarray _reconstruct")
        self.array = None

    def __setstate__(self, state):
        if not isinstance(state, tuple) or len(state) != 5 or state[0] != 1 or not isinstance(state[3], bool):
            raise pickle.UnpicklingError("refusing an ndarray state that is not (1, shape, dtype, fortran, bytes)")
        _, shape, spec, fortran, raw = state
        self.array = _checked_array(raw, spec, shape, fortran)


def _scalar(spec, raw):
    """``numpy...multiarray.scalar(dtype, bytes)``: one numeric value."""
    return _checked_array(raw, spec, ())[()]


def _frombuffer(buf, spec, shape, order="C"):
    """``numpy...numeric._frombuffer``: an array pickled with protocol 5 (buffer in-band)."""
    return _checked_array(buf, spec, shape, order == "F")


def _latin1(text="", encoding="latin1"):
    """``_codecs.encode`` / ``bytes`` as protocol 0-2 pickles use them for bytes: str -> latin-1 bytes only."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError(f"refusing _codecs.encode({type(text).__name__}, {encoding!r})")
    return text.encode("latin1")


_NDARRAY = object()  # stands for numpy.ndarray; not callable, only accepted as _reconstruct's first argument


def _finish(value, depth: int = 0, memo: dict | None = None):
    """Replace array builders by their arrays (dicts, lists and tuples walked; nothing else is left). A node the
    pickle shares (``l = [l, l]`` nested 22 times: 870 KB, 4 M paths) is converted once and stays shared
    (``memo`` by id), so the walk costs the pickle's size, not its number of paths; deeper than
    ``MAX_PICKLE_DEPTH`` (a cycle included) is refused."""
    if depth > MAX_PICKLE_DEPTH:
        raise pickle.UnpicklingError(f"refusing a pickle nested deeper than {MAX_PICKLE_DEPTH}")
    memo = {} if memo is None else memo
    if id(value) in memo:
        return memo[id(value)]
    if isinstance(value, _ArraySpec):
        if value.array is None:
            raise pickle.UnpicklingError("refusing an ndarray without its data")
        out = value.array
    elif isinstance(value, _DTypeSpec):
        out = value.dtype
    elif value is _NDARRAY:
        raise pickle.UnpicklingError("refusing a bare numpy.ndarray reference")
    elif isinstance(value, dict):
        out = {_finish(k, depth + 1, memo): _finish(v, depth + 1, memo) for k, v in value.items()}
    elif isinstance(value, (list, tuple)):
        out = type(value)(_finish(v, depth + 1, memo) for v in value)
    else:
        return value
    memo[id(value)] = out
    return out


class _ArrayUnpickler(pickle.Unpickler):
    """Unpickles dicts/lists of numeric numpy arrays and plain Python values only (no code, no object dtypes)."""

    ALLOWED: dict[tuple[str, str], object] = {
        ("numpy", "ndarray"): _NDARRAY,
        ("numpy", "dtype"): _DTypeSpec,
        **{(m, "_reconstruct"): _ArraySpec for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
        **{(m, "scalar"): _scalar for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
        **{(m, "_frombuffer"): _frombuffer for m in ("numpy.core.numeric", "numpy._core.numeric")},
        ("_codecs", "encode"): _latin1,
        ("builtins", "bytes"): _latin1,
        ("__builtin__", "bytes"): _latin1,
        ("collections", "OrderedDict"): dict,
    }

    def find_class(self, module: str, name: str):
        if (module, name) not in self.ALLOWED:
            raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name} (only numeric numpy arrays allowed)")
        return self.ALLOWED[(module, name)]


def load_gmr_pickle(f) -> object:
    """The object in a GMR pickle stream, numeric arrays and plain values only (``pickle.UnpicklingError``)."""
    return _finish(_ArrayUnpickler(f).load())


def read_gmr(path: Path, meta: ClipMeta) -> RawMotion:
    """GMR pickle: ``fps``, ``root_pos`` (T, 3), ``root_rot`` (T, 4) xyzw, ``dof_pos`` (T, 29)."""
    try:
        with open(path, "rb") as f:
            data = load_gmr_pickle(f)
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
        bodies = raw.body_names
        if bodies is None:
            bodies = establish_body_order(path, raw, perm, what, meta.joint_order)
        check_against_bodies(path, raw.root_pos, raw.root_quat, raw.joint_pos[:, perm], bodies, raw.body_pos, what)
    num_obj = 0 if raw.object_pos is None else raw.object_pos.shape[0]
    assets = tuple(meta.object_assets) or ("object",) * num_obj
    if len(assets) != num_obj:
        raise MotionFormatError(
            path, "object_assets", f"expected {num_obj} asset ids (one per object track), got {list(assets)}"
        )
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
        raise MotionFormatError(
            path,
            "fps",
            f"expected at least {MIN_FRAMES} frames at {fps:g} Hz, got "
            f"{out.num_frames} from {clip.num_frames} frames at {clip.fps:g} Hz (too short)",
        )
    return out


def body_fk_error(root_pos, root_quat, joint_pos, body_names, body_pos) -> float:
    """Median distance (m) between FK of the joints (JOINT_NAMES order) and the file's ``body_pos (T, B, 3)``.

    Bodies are matched by name (``body_names`` per column); the ones CHIP's G1 lacks are skipped; NaN when none
    is shared. ``BODY_CHECK_FRAMES`` evenly spaced frames are compared.
    """
    shared = [b for b in body_names if b in BODY_NAMES]
    if not shared:
        return float("nan")
    frames = np.unique(np.linspace(0, len(root_pos) - 1, min(BODY_CHECK_FRAMES, len(root_pos))).astype(int))
    fk_pos, _ = fk_batched(np.concatenate([root_pos, root_quat, joint_pos], axis=1)[frames])  # (F, 30, 3)
    ours = fk_pos[:, [BODY_NAMES.index(b) for b in shared]]
    theirs = body_pos[frames][:, [list(body_names).index(b) for b in shared]]
    return float(np.median(np.linalg.norm(ours - theirs, axis=-1)))


def check_against_bodies(
    path: Path, root_pos, root_quat, joint_pos, body_names, body_pos, what: str = "joint order"
) -> float:
    """Raise unless FK of the joints (JOINT_NAMES order) lands on the file's bodies; returns the median error (m).

    Catches a wrong joint order (e.g. IsaacLab order read as Unitree order); bodies are matched by name.
    """
    err = body_fk_error(root_pos, root_quat, joint_pos, body_names, body_pos)
    if np.isnan(err):
        return 0.0
    if err > BODY_CHECK_TOL:
        raise MotionFormatError(
            path,
            "joint_pos",
            f"joints read with the {what} do not reproduce body_pos_w (median FK error {err:.3f} m "
            f"> {BODY_CHECK_TOL} m); pass the right joint order (--joint-order {'/'.join(JOINT_ORDERS)})",
        )
    return err


def establish_body_order(path: Path, raw: RawMotion, perm: np.ndarray, what: str, joint_order: str) -> tuple[str, ...]:
    """Names of the columns of an unnamed ``body_pos_w``: the one order of ``BODY_ORDERS`` FK reproduces.

    A BeyondMimic file saved in PhysX/IsaacLab body order but read as MuJoCo order trains a policy on the wrong
    bodies (mjlab #777). Raises ``MotionFormatError`` (field ``body_names``) when no known order fits, when both
    do, or when the file does not hold the G1's 30 bodies; names a joint order under which one would fit.
    """
    num = raw.body_pos.shape[1]
    if num != len(BODY_NAMES):
        raise MotionFormatError(
            path,
            "body_names",
            f"missing, and body_pos_w has {num} bodies, not the G1's "
            f"{len(BODY_NAMES)}: cannot establish the body order; save body_names with the file",
        )

    def errors(p: np.ndarray) -> dict[str, float]:
        joints = raw.joint_pos[:, p]
        return {
            k: body_fk_error(raw.root_pos, raw.root_quat, joints, names, raw.body_pos)
            for k, names in BODY_ORDERS.items()
        }

    errs = errors(perm)
    fits = [k for k, e in errs.items() if e <= BODY_CHECK_TOL]
    if len(fits) == 1:
        return BODY_ORDERS[fits[0]]
    shown = ", ".join(f"{k} {e:.3f} m" for k, e in errs.items())
    if len(fits) > 1:
        raise MotionFormatError(
            path,
            "body_names",
            f"missing, and body_pos_w fits several body orders ({shown}): "
            "cannot establish the body order; save body_names with the file",
        )
    hint = ""
    if raw.joint_names is None:
        for order, names in JOINT_ORDERS.items():
            other = errors(joint_permutation(str(path), names)) if order != joint_order else errs
            if order != joint_order and min(other.values()) <= BODY_CHECK_TOL:
                hint = f"; it fits with --joint-order {order}"
    raise MotionFormatError(
        path,
        "body_names",
        f"missing, and FK of the joints ({what}) reproduces body_pos_w in no known body order "
        f"(median error {shown}; limit {BODY_CHECK_TOL} m): cannot establish the body order; save body_names and "
        f"joint_names with the file{hint}",
    )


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


def refuse_foreign_outputs(outputs: list[Path]) -> None:
    """``OutputExists`` (one line) when an output path holds anything but a CHIP clip (``is_clip_file``): the
    importer replaces only clips, never e.g. a checkpoint, a corpus file or another program's ``.npz``."""
    from chip.motion.clip import is_clip_file
    from chip.utils.checkpoint import OutputExists

    foreign = [p for p in outputs if (p.exists() or p.is_symlink()) and not (p.is_file() and is_clip_file(p))]
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise OutputExists(
            f"output {foreign[0]}{more} exists and is not a CHIP clip; refusing to replace it: pass "
            "another output path or delete it first"
        )


def import_path(
    src: str | Path, dst: str | Path, fmt: str, meta: ClipMeta | None = None, progress: bool = True
) -> tuple[list[Path], dict[Path, str]]:
    """Import a file to ``dst`` (.npz), or every ``fmt`` file under directory ``src`` into directory ``dst``.

    Returns (written clip paths, {bad input file: error message}); bad files are reported, the rest converted.
    Refuses (``ValueError``) an output that would overwrite an input, an existing directory as the output of a
    file input, and (``OutputExists``, before anything is written) an output path holding anything but a clip. Stale
    ``.*.tmp`` files of killed writes in ``dst`` are removed first.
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
        refuse_foreign_outputs([out])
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
    refuse_foreign_outputs([dst / p.relative_to(src).with_suffix(".npz") for p in files])  # before any write
    clean_stale_tmp(dst, recursive=True)
    written, failed = [], {}
    for path in tqdm(files, desc=f"import {fmt}", unit="file", disable=not progress):
        try:
            clip = import_file(path, fmt, replace(meta, name=""))  # each clip named after its file
            written.append(clip.save(dst / path.relative_to(src).with_suffix(".npz")))
        except MotionFormatError as e:
            failed[path] = str(e)
    return written, failed
