"""The CHIP motion clip: one self-describing ``.npz`` per clip (format version 1).

Fields (T frames at ``fps``, O objects, O may be 0; quaternions wxyz, world z-up, metres, radians):

=================  ============  ==========================================================
field              shape/dtype   meaning
=================  ============  ==========================================================
format_version     int           ``FORMAT_VERSION`` (1)
fps                float         frames per second, > 0
root_pos           (T, 3)        pelvis (free joint) position in the world
root_quat          (T, 4)        pelvis orientation, wxyz, unit norm
joint_pos          (T, 29)       joint angles, columns named by ``joint_names``
joint_names        (29,) str     must be a permutation of ``chip.robot.g1.JOINT_NAMES``
object_names       (O,) str      instance names (unique)
object_assets      (O,) str      asset ids, e.g. "trashcan", "plasticbox", "largetable", "woodchair", "box"
object_pos         (O, T, 3)     object body origin in the world
object_quat        (O, T, 4)     object orientation, wxyz, unit norm
object_active      (O, T) bool   whether the object takes part in the motion at that frame
scene_id           str           "" = no scene, else e.g. "room_007"
text               str           free-text description
text_embedding     (384,) or (0,) L2-normalised sentence embedding of ``text`` (``scripts/embed_text.py``);
                                 empty = none. Training reads it; it never loads the text model
category           str           one of ``chip.motion.categories.CATEGORIES``
source, license    str           provenance of the motion
name               str           clip name ("" on disk = file stem on load)
=================  ============  ==========================================================

Body poses and velocities are never stored: they are recomputed by forward kinematics on CHIP's G1 model
(``chip.motion.kinematics``). In memory, joint columns are always in ``JOINT_NAMES`` order (a permuted file is
reordered by name on load/construction). Arrays are stored as float32 and held as float64.

A clip file (``load``) and an imported clip have at least ``MIN_FRAMES`` (2) frames (in memory, one frame
is allowed for tests of edge cases).

Plausibility limits, checked on construction and so on every load and import (``MotionFormatError`` naming the
file and field); each catches a clip that is silently wrong rather than merely unusual:

- ``fps`` within ``FPS_RANGE`` (2.5 .. 1000 Hz, the importers' source range), and a clip of two or more frames
  lasts between ``MIN_DURATION_S`` (one 50 Hz control step, 0.02 s: shorter, every episode times out at once)
  and ``MAX_DURATION_S`` (1 h: longer means a wrong frame rate, e.g. frames per minute).
- ``joint_pos`` within the G1's joint ranges (``joint_limits()``, from the MJCF) widened by ``JOINT_LIMIT_TOL``
  (0.3 rad): retargeting overshoots a little (the synthetic test clips by up to 0.04 rad, the procedural corpus
  not at all); degrees for radians or a wrong joint order overshoot by far more.
- ``root_pos`` and ``object_pos``: |x|, |y| ≤ ``MAX_ABS_XY_M`` (1 km) and z within ``Z_RANGE_M`` (-1 .. 5 m;
  the corpus' pelvis stays within 0.47 .. 0.85 m).
- ``object_assets`` registered in ``chip.assets.objects``; a clip of an object category
  (``chip.motion.categories.CATEGORY_OBJECT``) carries its category's object and no other object category's
  object (a trashcan clip with a box would train the trashcan expert on a box). ``MotionClip.load`` turns every decode
  problem of a file
(truncated or corrupt zip/zlib data, missing or mistyped fields) into one ``MotionFormatError`` naming the
file; ``save`` writes atomically (a hidden temp file, then a rename).
"""

from __future__ import annotations

import dataclasses
import functools
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from chip.motion.categories import CATEGORIES, CATEGORY_OBJECT
from chip.robot.g1 import JOINT_NAMES, NUM_JOINTS

FORMAT_VERSION = 1
MIN_FRAMES = 2  # clip files and imports: a 1-frame clip has zero duration, every episode on it would time out
TEXT_DIM = 384  # all-MiniLM-L6-v2 (the paper's CLIP weights cannot be had here)
QUAT_NORM_TOL = 1e-3  # |‖q‖ - 1| allowed before a quaternion counts as not unit; accepted ones are renormalised

FPS_RANGE = (2.5, 1000.0)  # Hz
CONTROL_DT = 0.02  # s, the envs' control step (4 x 0.005 s physics)
MIN_DURATION_S, MAX_DURATION_S = CONTROL_DT, 3600.0
JOINT_LIMIT_TOL = 0.3  # rad beyond the MJCF joint range still accepted
MAX_ABS_XY_M = 1000.0
Z_RANGE_M = (-1.0, 5.0)

REQUIRED_FIELDS = ("format_version", "fps", "root_pos", "root_quat", "joint_pos", "joint_names", "category")
STRING_FIELDS = ("scene_id", "text", "category", "source", "license", "name")
ARRAY_FIELDS = ("root_pos", "root_quat", "joint_pos", "object_pos", "object_quat", "object_active")
# what ``load`` reads of a file: the format's fields only (any other member is never decompressed), each at most
# FIELD_BYTES (declared uncompressed size, checked before reading): per-frame arrays up to 1 h at 1000 Hz of
# float64 joint_pos (835 MB) ... in practice 50 Hz float32 (21 MB for 1 h); everything else is small
CLIP_FIELDS = tuple(
    dict.fromkeys((*REQUIRED_FIELDS, *ARRAY_FIELDS, "object_names", "object_assets", "text_embedding", *STRING_FIELDS))
)
ARRAY_FIELD_BYTES, SMALL_FIELD_BYTES = 1 << 30, 1 << 20


class MotionFormatError(ValueError):
    """A motion file or clip is malformed; the message names the file, the field and what was expected."""

    def __init__(self, where: str | Path, field_name: str, expected: str):
        self.where, self.field, self.expected = str(where), field_name, expected
        super().__init__(f"{where}: field '{field_name}': {expected}")


def _float_array(where: str, name: str, value, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (None = any size)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise MotionFormatError(where, name, f"expected a numeric array, got {type(value).__name__}") from e
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise MotionFormatError(where, name, f"expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise MotionFormatError(where, name, f"expected finite values, found NaN/Inf at index {bad}")
    return arr


@functools.lru_cache(maxsize=1)
def joint_limits() -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` (29,) rad: the G1 joint ranges of the MJCF, in ``JOINT_NAMES`` order."""
    from chip.robot.g1 import load_model

    model = load_model()
    rng = np.array([model.jnt_range[model.joint(n).id] for n in JOINT_NAMES])  # (29, 2)
    return rng[:, 0], rng[:, 1]


def check_joint_range(where: str, joint_pos: np.ndarray, tol: float = JOINT_LIMIT_TOL) -> None:
    """Raise unless ``joint_pos (T, 29)`` (``JOINT_NAMES`` order) lies within the G1 ranges widened by ``tol``."""
    lo, hi = joint_limits()
    excess = np.maximum(joint_pos - hi, lo - joint_pos)  # (T, 29), > 0 outside the range
    if excess.size and excess.max() > tol:
        t, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
        raise MotionFormatError(
            where,
            "joint_pos",
            f"{JOINT_NAMES[j]} = {joint_pos[t, j]:.3f} rad at frame {t} is outside the G1's "
            f"range [{lo[j]:.3f}, {hi[j]:.3f}] by more than {tol} rad (degrees instead of radians? wrong joint order?)",
        )


def check_positions(where: str, name: str, pos: np.ndarray) -> None:
    """Raise unless every position ``(..., 3)`` has |x|, |y| <= ``MAX_ABS_XY_M`` and z within ``Z_RANGE_M``."""
    if pos.size == 0:
        return
    z_lo, z_hi = Z_RANGE_M
    bad = (np.abs(pos[..., :2]).max(-1) > MAX_ABS_XY_M) | (pos[..., 2] < z_lo) | (pos[..., 2] > z_hi)
    if np.any(bad):
        idx = np.argwhere(bad)[0].tolist()
        raise MotionFormatError(
            where,
            name,
            f"{np.round(pos[tuple(idx)], 3).tolist()} at index {idx} is not a plausible position "
            f"(expected |x|, |y| <= {MAX_ABS_XY_M:g} m and z in [{z_lo:g}, {z_hi:g}] m)",
        )


def check_unit_quats(where: str, name: str, quat: np.ndarray, tol: float = QUAT_NORM_TOL) -> np.ndarray:
    """Raise unless every quaternion in ``quat (..., 4)`` has unit norm within ``tol``; return them renormalised."""
    norm = np.linalg.norm(quat, axis=-1)  # (...)
    bad = np.abs(norm - 1.0) > tol
    if np.any(bad):
        idx = np.argwhere(bad)[0].tolist()
        raise MotionFormatError(
            where, name, f"expected unit quaternions (wxyz), norm {norm[tuple(idx)]:.4f} at index {idx}"
        )
    return quat / norm[..., None]


def _string_tuple(where: str, name: str, value, length: int | None = None) -> tuple[str, ...]:
    arr = np.asarray(value)
    if arr.ndim != 1 or (arr.size and arr.dtype.kind not in "US"):
        raise MotionFormatError(where, name, f"expected a 1-D array of strings, got {arr.dtype} {arr.shape}")
    out = tuple(str(s) for s in arr.tolist())
    if length is not None and len(out) != length:
        raise MotionFormatError(where, name, f"expected {length} names, got {len(out)}")
    return out


def joint_permutation(where: str, names: tuple[str, ...]) -> np.ndarray:
    """Column indices ``perm`` so that ``joint_pos[:, perm]`` is in ``JOINT_NAMES`` order; raises if not a
    permutation."""
    if len(names) != NUM_JOINTS:
        raise MotionFormatError(where, "joint_names", f"expected {NUM_JOINTS} G1 joint names, got {len(names)}")
    unknown = [n for n in names if n not in JOINT_NAMES]
    missing = [n for n in JOINT_NAMES if n not in names]
    if unknown or missing or len(set(names)) != len(names):
        raise MotionFormatError(
            where,
            "joint_names",
            f"expected a permutation of chip.robot.g1.JOINT_NAMES; unknown {unknown}, missing {missing}",
        )
    return np.array([names.index(n) for n in JOINT_NAMES], dtype=np.int64)


@dataclass(kw_only=True)
class MotionClip:
    """One reference motion; see the module docstring for fields, units and frames.

    Construction validates every field (``MotionFormatError``), renormalises quaternions, and reorders
    ``joint_pos`` columns into ``JOINT_NAMES`` order when ``joint_names`` is a permutation.
    """

    fps: float
    root_pos: np.ndarray  # (T, 3)
    root_quat: np.ndarray  # (T, 4) wxyz
    joint_pos: np.ndarray  # (T, 29)
    category: str
    joint_names: tuple[str, ...] = JOINT_NAMES
    object_names: tuple[str, ...] = ()
    object_assets: tuple[str, ...] = ()
    object_pos: np.ndarray | None = None  # (O, T, 3); None = no objects
    object_quat: np.ndarray | None = None  # (O, T, 4) wxyz
    object_active: np.ndarray | None = None  # (O, T) bool; None = always active
    scene_id: str = ""
    text: str = ""
    text_embedding: np.ndarray | None = None  # (TEXT_DIM,) unit norm, or None / (0,) = no embedding
    source: str = ""
    license: str = ""
    name: str = ""
    origin: str = field(default="<MotionClip>", repr=False, compare=False)  # file or label used in errors

    def __post_init__(self) -> None:
        w = self.origin
        try:
            self.fps = float(self.fps)
        except (TypeError, ValueError) as e:
            raise MotionFormatError(w, "fps", f"expected a number, got {self.fps!r}") from e
        lo, hi = FPS_RANGE
        if not np.isfinite(self.fps) or not lo <= self.fps <= hi:
            raise MotionFormatError(w, "fps", f"expected a frame rate within [{lo:g}, {hi:g}] Hz, got {self.fps}")
        self.root_pos = _float_array(w, "root_pos", self.root_pos, (None, 3))
        t = self.root_pos.shape[0]
        if t < 1:
            raise MotionFormatError(w, "root_pos", "expected at least one frame, got 0")
        if t >= 2 and not MIN_DURATION_S <= (t - 1) / self.fps <= MAX_DURATION_S:
            raise MotionFormatError(
                w,
                "fps",
                f"{t} frames at {self.fps:g} Hz last {(t - 1) / self.fps:.4g} s; expected between "
                f"{MIN_DURATION_S:g} s (one control step) and {MAX_DURATION_S:g} s (a wrong frame rate?)",
            )
        check_positions(w, "root_pos", self.root_pos)
        self.root_quat = check_unit_quats(w, "root_quat", _float_array(w, "root_quat", self.root_quat, (t, 4)))
        self.joint_names = _string_tuple(w, "joint_names", self.joint_names)
        perm = joint_permutation(w, self.joint_names)
        self.joint_pos = _float_array(w, "joint_pos", self.joint_pos, (t, NUM_JOINTS))[:, perm]
        self.joint_names = JOINT_NAMES
        check_joint_range(w, self.joint_pos)
        self._check_objects(t)
        self._check_text_embedding()
        for name in STRING_FIELDS:
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and value.ndim == 0:
                value = value.item()
            if not isinstance(value, str):
                raise MotionFormatError(w, name, f"expected a string, got {type(value).__name__}")
            setattr(self, name, value)
        if self.category not in CATEGORIES:
            raise MotionFormatError(w, "category", f"expected one of {list(CATEGORIES)}, got {self.category!r}")
        self._check_category_objects()

    def _check_objects(self, t: int) -> None:
        w = self.origin
        self.object_names = _string_tuple(w, "object_names", self.object_names)
        o = len(self.object_names)
        if len(set(self.object_names)) != o:
            raise MotionFormatError(w, "object_names", f"expected unique names, got {list(self.object_names)}")
        self.object_assets = _string_tuple(w, "object_assets", self.object_assets, length=o)
        if o == 0 and self.object_pos is None and self.object_quat is None:
            self.object_pos, self.object_quat = np.zeros((0, t, 3)), np.zeros((0, t, 4))
        if self.object_pos is None or self.object_quat is None:
            raise MotionFormatError(w, "object_pos", f"expected object_pos and object_quat for {o} objects")
        from chip.assets.objects import OBJECT_ASSETS

        unknown = [a for a in self.object_assets if a not in OBJECT_ASSETS]
        if unknown:
            raise MotionFormatError(
                w,
                "object_assets",
                f"unknown object asset(s) {unknown}; registered ids: {sorted(OBJECT_ASSETS)} (chip.assets.objects)",
            )
        self.object_pos = _float_array(w, "object_pos", self.object_pos, (o, t, 3))
        check_positions(w, "object_pos", self.object_pos)
        quat = _float_array(w, "object_quat", self.object_quat, (o, t, 4))
        self.object_quat = check_unit_quats(w, "object_quat", quat)
        if self.object_active is None:
            self.object_active = np.ones((o, t), dtype=bool)
        active = np.asarray(self.object_active)
        if active.shape != (o, t) or active.dtype.kind not in "bui":
            raise MotionFormatError(
                w, "object_active", f"expected a bool array ({o}, {t}), got {active.dtype} {active.shape}"
            )
        self.object_active = active.astype(bool)

    def _check_category_objects(self) -> None:
        """An object category's clip carries its object and no other object category's object (a locomotion or
        scene clip may carry any registered object)."""
        own = CATEGORY_OBJECT.get(self.category)
        if own is None:
            return
        foreign = sorted({a for a in self.object_assets if a in CATEGORY_OBJECT.values() and a != own})
        if foreign:
            raise MotionFormatError(
                self.origin,
                "object_assets",
                f"a {self.category!r} clip carries {foreign}, the object of another category; expected {[own]}",
            )
        if own not in self.object_assets:
            raise MotionFormatError(
                self.origin,
                "object_assets",
                f"a {self.category!r} clip must carry its object {own!r}; got {list(self.object_assets)}",
            )

    def _check_text_embedding(self) -> None:
        e = np.zeros(0) if self.text_embedding is None else np.asarray(self.text_embedding, dtype=np.float64)
        if e.size == 0:
            self.text_embedding = np.zeros(0)
            return
        if e.shape != (TEXT_DIM,) or not np.isfinite(e).all():
            raise MotionFormatError(
                self.origin, "text_embedding", f"expected ({TEXT_DIM},) finite values or (0,), got shape {e.shape}"
            )
        if abs(np.linalg.norm(e) - 1.0) > 1e-3:
            raise MotionFormatError(self.origin, "text_embedding", f"expected unit norm, got {np.linalg.norm(e):.4f}")
        self.text_embedding = e

    @property
    def num_frames(self) -> int:
        return self.root_pos.shape[0]

    @property
    def num_objects(self) -> int:
        return len(self.object_names)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame, ``(T - 1) / fps``."""
        return (self.num_frames - 1) / self.fps

    def qpos(self) -> np.ndarray:
        """MuJoCo robot qpos per frame (T, 36): root xyz, root wxyz, 29 joints."""
        return np.concatenate([self.root_pos, self.root_quat, self.joint_pos], axis=1)

    def replace(self, **changes) -> MotionClip:
        """A validated copy with ``changes`` applied (e.g. resampled arrays and a new fps)."""
        return dataclasses.replace(self, **changes)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The on-disk dict of arrays (float32 numbers, unicode strings, no pickles)."""
        f32 = np.float32
        return {
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "fps": np.array(self.fps, dtype=np.float64),
            "root_pos": self.root_pos.astype(f32),
            "root_quat": self.root_quat.astype(f32),
            "joint_pos": self.joint_pos.astype(f32),
            "joint_names": np.array(self.joint_names, dtype=str),
            "object_names": np.array(self.object_names, dtype="U64"),
            "object_assets": np.array(self.object_assets, dtype="U64"),
            "object_pos": self.object_pos.astype(f32),
            "object_quat": self.object_quat.astype(f32),
            "object_active": self.object_active.astype(bool),
            "text_embedding": self.text_embedding.astype(f32),
            **{k: np.array(getattr(self, k), dtype=str) for k in STRING_FIELDS},
        }

    def save(self, path: str | Path) -> Path:
        """Write the clip to ``path`` (``.npz`` appended if missing, parent dirs created); returns the path."""
        from chip.utils.checkpoint import atomic_write_bytes

        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        buf = io.BytesIO()
        np.savez_compressed(buf, **self.to_arrays())
        return atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> MotionClip:
        """Read and validate a clip file; raises ``MotionFormatError`` naming the file and field on bad input."""
        path = Path(path)
        arrays = read_clip_fields(path)
        try:
            clip = cls.from_arrays(arrays, origin=str(path))
        except MotionFormatError:
            raise
        except Exception as e:  # noqa: BLE001 - any other decode problem of the contents
            raise MotionFormatError(path, "<contents>", f"expected a valid clip ({_reason(e)})") from e
        if clip.num_frames < MIN_FRAMES:
            raise MotionFormatError(path, "root_pos", f"expected at least {MIN_FRAMES} frames, got {clip.num_frames}")
        return clip

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], origin: str = "<arrays>") -> MotionClip:
        """Build a clip from the on-disk dict (see ``to_arrays``)."""
        for name in REQUIRED_FIELDS:
            if name not in arrays:
                raise MotionFormatError(origin, name, "required field is missing")
        version = int(np.asarray(arrays["format_version"]).item())
        if version != FORMAT_VERSION:
            raise MotionFormatError(origin, "format_version", f"expected {FORMAT_VERSION}, got {version}")
        fps = np.asarray(arrays["fps"])
        if fps.size != 1:
            raise MotionFormatError(origin, "fps", f"expected a scalar, got shape {fps.shape}")
        kwargs = {k: arrays[k] for k in ("root_pos", "root_quat", "joint_pos", "joint_names")}
        for k in ("object_names", "object_assets", "object_pos", "object_quat", "object_active", "text_embedding"):
            if k in arrays:
                kwargs[k] = arrays[k]
        for k in STRING_FIELDS:
            if k in arrays:
                kwargs[k] = np.asarray(arrays[k]).item() if np.asarray(arrays[k]).ndim == 0 else arrays[k]
        if not kwargs.get("name") and origin.endswith(".npz"):
            kwargs["name"] = Path(origin).stem
        return cls(fps=fps.item(), origin=origin, **kwargs)


def _reason(e: BaseException) -> str:
    """``Type: first line of the message`` of an exception, for one-line errors."""
    msg = str(e).strip().splitlines()
    return f"{type(e).__name__}: {msg[0]}" if msg else type(e).__name__


def read_npz(path: str | Path, expected: str = "a readable .npz file") -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` (no pickles); any read/decode error becomes ``MotionFormatError(path)``."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception as e:  # noqa: BLE001 - BadZipFile, zlib.error, EOFError, ValueError, OSError, ...
        raise MotionFormatError(path, "<file>", f"expected {expected} ({_reason(e)})") from e


def is_clip_file(path: str | Path) -> bool:
    """Whether ``path`` is a CHIP clip file (an ``.npz`` holding the clip's required fields); reads only the
    archive's directory, never an array. What the importer may replace (``chip.motion.importers``)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except Exception:  # noqa: BLE001 - not a zip: not a clip
        return False
    return all(f"{k}.npy" in names for k in REQUIRED_FIELDS)


def field_bound(name: str) -> int:
    """The most bytes (uncompressed) ``read_clip_fields`` reads of the clip field ``name``."""
    return ARRAY_FIELD_BYTES if name in ARRAY_FIELDS else SMALL_FIELD_BYTES


def read_clip_fields(path: str | Path, fields: tuple[str, ...] = CLIP_FIELDS) -> dict[str, np.ndarray]:
    """The clip's ``fields`` present in the ``.npz`` (no pickles), each checked against ``field_bound`` on its
    declared size before it is read; other members are not read. A field over its bound or any decode error
    is a ``MotionFormatError`` naming the file (and the field)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {}
            for name in fields:
                if name not in data.files:
                    continue
                names = data.zip.namelist()
                size = data.zip.getinfo(f"{name}.npy" if f"{name}.npy" in names else name).file_size
                if size > field_bound(name):
                    raise MotionFormatError(
                        path, name, f"expected at most {field_bound(name)} bytes, the file declares {size}"
                    )
                out[name] = data[name]
            return out
    except MotionFormatError:
        raise
    except Exception as e:  # noqa: BLE001 - BadZipFile, zlib.error, EOFError, ValueError, OSError, ...
        raise MotionFormatError(path, "<file>", f"expected a readable .npz clip ({_reason(e)})") from e


def peek_category(path: str | Path) -> str | None:
    """The ``category`` of a clip file, reading only that field; None if it cannot be read."""
    try:
        value = read_clip_fields(path, ("category",))["category"]
        return str(value.item()) if value.ndim == 0 else None
    except Exception:  # noqa: BLE001 - the full load names the problem
        return None
