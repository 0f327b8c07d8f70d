"""Batched motion library: all clips of a corpus on one device as packed tensors, sampled and queried in one call.

Corpus layout. ``corpus`` is one of

- a directory: every ``*.npz`` clip below it (recursively). If ``corpus.yaml`` sits at its root it lists the
  sources (as below); otherwise the whole directory is one source of weight 1.
- a yaml file ``sources: [{name: locomotion, path: locomotion/, weight: 0.05}, ...]``; each ``path`` (a
  directory searched recursively, or one ``.npz``) is relative to the yaml file and must resolve inside the
  yaml's directory (the corpus); an optional ``heldout: [clip names]`` reserves more clips of that source for
  evaluation (see below).
- a list of ``MotionClip`` objects (one source of weight 1), handy for tests and benchmarks.

Inside a corpus, hidden entries (``.name``) are skipped; a symlink (to a sub-directory or a clip) is followed
when it resolves inside the corpus directory and refused (``CorpusError``) otherwise; a ``*.npz`` that is not a
regular file (FIFO, device, broken link) is refused without being opened.

Split. ``split="train"`` (the default, so every training stage) leaves out the reserved held-out clips
(``chip.motion.split.HELDOUT_CLIPS`` and the sources' ``heldout`` lists, matched by clip name or provenance),
whatever the corpus or filters say; ``split="real_heldout"`` keeps exactly them (evaluation on real motion no
training stage saw). ``excluded_heldout`` lists the names a library left out.

Loading reads each file's ``category`` field first and fully loads only the clips the ``categories`` filter
keeps, so a corrupt clip of another category does not stop training; a bad file that is needed raises
``MotionFormatError`` naming it. Corpus-level problems (unreadable yaml, bad fields, no clips, all weights
zero) raise ``CorpusError`` (one line naming the file and the field).

Sampling. A source is drawn with probability proportional to its ``weight`` (renormalised over the sources
that keep clips after the ``categories`` filter); within a source a clip is drawn with probability proportional
to its duration, so every second of a source's motion is equally likely. The start time is uniform in
``[0, length)``.

Query. For clip ids and times (seconds from the clip start, clamped to ``[0, length]``) ``query`` returns a
``MotionFrame`` interpolated linearly between the two neighbouring frames (quaternions by normalised lerp;
they are stored sign-continuous so this is the shorter arc; at 50 Hz nlerp deviates from slerp by far less
than 1e-4 rad). All quantities are in the world frame
(z-up, metres, radians, seconds; quaternions wxyz). Body poses are MuJoCo body frames of CHIP's G1 model
recomputed by FK at load time; velocities are central finite differences at the clip's fps
(``chip.motion.kinematics``). Object slots beyond a clip's own objects are padded: position 0, identity
quaternion, zero velocity, inactive. ``object_active`` takes the nearest frame.

Load cost: FK runs on ``device`` in chunks (no cache; ~7 us/frame on a slow 2-core CPU, i.e. ~15 s for a 12 h
corpus at 50 Hz, much less on a GPU), with progress bars for reading files and for FK.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch
import yaml
from tqdm import tqdm

from chip.motion.categories import CATEGORIES, category_index
from chip.motion.clip import MotionClip, peek_category
from chip.motion.kinematics import angular_velocity, fk_torch, linear_velocity, neighbour_frames
from chip.motion.split import check_library_split, is_reserved_heldout
from chip.robot.g1 import NUM_JOINTS, TRACKING_BODIES, body_indices
from chip.utils.rotations_np import quat_continuous

CORPUS_YAML = "corpus.yaml"
FK_FRAMES_PER_CHUNK = 65536
NUM_TRACK = len(TRACKING_BODIES)  # 14


@dataclass
class MotionFrame:
    """Reference state for a batch of B queries (world frame, wxyz, SI units); O = library ``max_objects``."""

    root_pos: torch.Tensor  # (B, 3)
    root_quat: torch.Tensor  # (B, 4)
    root_lin_vel: torch.Tensor  # (B, 3)
    root_ang_vel: torch.Tensor  # (B, 3)
    joint_pos: torch.Tensor  # (B, 29)
    joint_vel: torch.Tensor  # (B, 29)
    body_pos: torch.Tensor  # (B, 14, 3) TRACKING_BODIES
    body_quat: torch.Tensor  # (B, 14, 4)
    body_lin_vel: torch.Tensor  # (B, 14, 3)
    body_ang_vel: torch.Tensor  # (B, 14, 3)
    object_pos: torch.Tensor  # (B, O, 3)
    object_quat: torch.Tensor  # (B, O, 4)
    object_lin_vel: torch.Tensor  # (B, O, 3)
    object_ang_vel: torch.Tensor  # (B, O, 3)
    object_active: torch.Tensor  # (B, O) bool
    scene_index: torch.Tensor  # (B,) long, -1 = no scene, else index into MotionLibrary.scene_ids
    category: torch.Tensor  # (B,) long, index into CATEGORIES


class CorpusError(ValueError):
    """A corpus (yaml or directory) is malformed; the message names the file and the field."""


class EmptyCorpusError(CorpusError):
    """No clip of the requested categories in the corpus."""


@dataclass
class Source:
    name: str
    weight: float
    files: list[Path]
    heldout: frozenset[str] = frozenset()  # clip names of this source reserved for evaluation


# ------------------------------------------------------------------------------------------- corpus discovery
def _clip_files(path: Path, root: Path) -> list[Path]:
    """Every ``*.npz`` at or below ``path`` (sorted), following symlinks that resolve inside ``root`` (resolved).

    Hidden entries are skipped; a symlink leaving ``root`` or a ``*.npz`` that is not a regular file raises
    ``CorpusError``; a directory reached twice (two links, or a link back to an ancestor) is walked once.
    """
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: corpus source path does not exist")
    found: list[Path] = []
    walked: set[Path] = set()
    pending = [path]
    while pending:
        directory = pending.pop()
        real = directory.resolve()
        if real in walked:
            continue
        walked.add(real)
        for entry in directory.iterdir():
            if entry.name.startswith("."):
                continue
            if entry.is_symlink() and not (target := entry.resolve()).is_relative_to(root):
                raise CorpusError(
                    f"{entry}: symlink resolves to {target}, outside the corpus directory {root}; "
                    "move or copy the data into the corpus"
                )
            if entry.is_dir():
                pending.append(entry)
            elif entry.suffix == ".npz":
                if not entry.is_file():
                    raise CorpusError(f"{entry}: not a regular file (a FIFO, device or broken symlink); remove it")
                found.append(entry)
    return sorted(found)


def _yaml_error(e: yaml.YAMLError) -> str:
    """One line for a YAML error: problem and position."""
    mark = getattr(e, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    what = getattr(e, "problem", None) or " ".join(str(e).split())
    return f"{what}{where}"


def read_corpus_yaml(path: Path) -> list[Source]:
    """Sources listed in a corpus yaml (paths relative to the yaml file, inside its directory); ``CorpusError``
    on a bad file."""
    root = path.parent.resolve()
    try:
        spec = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise CorpusError(f"{path}: cannot read corpus yaml (not UTF-8 text)") from None
    except OSError as e:
        raise CorpusError(f"{path}: cannot read corpus yaml ({e.strerror})") from None
    except yaml.YAMLError as e:
        raise CorpusError(f"{path}: invalid corpus yaml ({_yaml_error(e)})") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("sources"), list) or not spec["sources"]:
        raise CorpusError(f"{path}: field 'sources': expected a non-empty list of {{name, path, weight}}")
    sources = []
    for i, entry in enumerate(spec["sources"]):
        if not isinstance(entry, dict) or "path" not in entry:
            raise CorpusError(f"{path}: field 'sources[{i}]': expected a mapping with 'path' (and 'name', 'weight')")
        raw = entry.get("weight", 1.0)
        weight = float(raw) if isinstance(raw, (int, float)) and not isinstance(raw, bool) else float("nan")
        if not np.isfinite(weight) or weight < 0:
            raise CorpusError(f"{path}: field 'sources[{i}].weight': expected a finite number >= 0, got {raw!r}")
        src_path = (path.parent / str(entry["path"])).resolve()
        if not src_path.is_relative_to(root):
            raise CorpusError(
                f"{path}: field 'sources[{i}].path': {entry['path']!r} resolves to {src_path}, outside "
                f"the corpus directory {root}"
            )
        held = entry.get("heldout", [])
        if not isinstance(held, list) or not all(isinstance(n, str) for n in held):
            raise CorpusError(f"{path}: field 'sources[{i}].heldout': expected a list of clip names, got {held!r}")
        try:
            files = _clip_files(src_path, root)
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: field 'sources[{i}].path': {src_path} does not exist") from None
        stems = {f.stem for f in files}
        unknown = sorted(n for n in held if n not in stems)
        if unknown:
            raise CorpusError(
                f"{path}: field 'sources[{i}].heldout': {unknown} name no clip of {entry['path']!r} "
                "(a misspelt name would leave its clip in training)"
            )
        for j, other in enumerate(sources):
            shared = set(map(Path.resolve, files)) & set(map(Path.resolve, other.files))
            if shared:
                raise CorpusError(
                    f"{path}: field 'sources[{i}].path': {entry['path']!r} shares {len(shared)} clip(s) "
                    f"with sources[{j}] ({other.name!r}), e.g. {sorted(shared)[0].name}; list each "
                    "clip folder once"
                )
        sources.append(Source(str(entry.get("name", entry["path"])), weight, files, frozenset(held)))
    return sources


def discover_sources(corpus: str | Path) -> list[Source]:
    """Sources of a corpus directory or yaml file (see module docstring)."""
    corpus = Path(corpus)
    if corpus.is_file() and corpus.suffix in (".yaml", ".yml"):
        return read_corpus_yaml(corpus)
    if corpus.is_dir() and (corpus / CORPUS_YAML).is_file():
        return read_corpus_yaml(corpus / CORPUS_YAML)
    if corpus.is_dir() and ((corpus / CORPUS_YAML).is_symlink() or (corpus / CORPUS_YAML).exists()):
        # read as a plain clip folder, its sources' weights and held-out lists would silently be lost
        raise CorpusError(
            f"{corpus / CORPUS_YAML}: exists but is not a readable file (a directory or a dangling "
            "symlink); fix or remove it"
        )
    if corpus.is_dir():
        return [Source(corpus.resolve().name or "corpus", 1.0, _clip_files(corpus, corpus.resolve()))]
    raise FileNotFoundError(f"{corpus}: expected a corpus directory or a .yaml source list")


# ------------------------------------------------------------------------------------------- packing
class _Layout:
    """Column layout of the packed per-frame tensor: linearly interpolated block, then quaternions."""

    def __init__(self, num_objects: int):
        o = num_objects
        lin = [
            ("root_pos", (3,)),
            ("root_lin_vel", (3,)),
            ("root_ang_vel", (3,)),
            ("joint_pos", (NUM_JOINTS,)),
            ("joint_vel", (NUM_JOINTS,)),
            ("body_pos", (NUM_TRACK, 3)),
            ("body_lin_vel", (NUM_TRACK, 3)),
            ("body_ang_vel", (NUM_TRACK, 3)),
            ("object_pos", (o, 3)),
            ("object_lin_vel", (o, 3)),
            ("object_ang_vel", (o, 3)),
            ("object_active", (o,)),
        ]
        self.slices: dict[str, tuple[slice, tuple[int, ...]]] = {}
        col = 0
        for name, shape in lin:
            size = int(np.prod(shape))
            self.slices[name] = (slice(col, col + size), shape)
            col += size
        self.num_lin = col
        self.num_quat = 1 + NUM_TRACK + o  # root, bodies, objects
        self.width = col + 4 * self.num_quat


def _clip_rows(clip: MotionClip, body_pos, body_quat, layout: _Layout, max_objects: int) -> np.ndarray:
    """Packed rows (T, width) of one clip from its FK results (T, 14, 3) / (T, 14, 4)."""
    t = clip.num_frames
    prev, nxt = neighbour_frames(np.array([t]))
    dt = 1.0 / clip.fps
    o = clip.num_objects
    obj_pos = np.zeros((t, max_objects, 3))
    obj_quat = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (t, max_objects, 1))
    obj_lin, obj_ang = np.zeros((t, max_objects, 3)), np.zeros((t, max_objects, 3))
    active = np.zeros((t, max_objects))
    if o:
        obj_pos[:, :o] = clip.object_pos.transpose(1, 0, 2)
        obj_quat[:, :o] = clip.object_quat.transpose(1, 0, 2)
        obj_lin[:, :o] = linear_velocity(obj_pos[:, :o], prev, nxt, dt)
        obj_ang[:, :o] = angular_velocity(obj_quat[:, :o], prev, nxt, dt)
        active[:, :o] = clip.object_active.T
    values = {
        "root_pos": clip.root_pos,
        "root_lin_vel": linear_velocity(clip.root_pos, prev, nxt, dt),
        "root_ang_vel": angular_velocity(clip.root_quat, prev, nxt, dt),
        "joint_pos": clip.joint_pos,
        "joint_vel": linear_velocity(clip.joint_pos, prev, nxt, dt),
        "body_pos": body_pos,
        "body_lin_vel": linear_velocity(body_pos, prev, nxt, dt),
        "body_ang_vel": angular_velocity(body_quat, prev, nxt, dt),
        "object_pos": obj_pos,
        "object_lin_vel": obj_lin,
        "object_ang_vel": obj_ang,
        "object_active": active,
    }
    rows = np.empty((t, layout.width), dtype=np.float32)
    for name, (sl, _) in layout.slices.items():
        rows[:, sl] = values[name].reshape(t, -1)
    quats = quat_continuous(np.concatenate([clip.root_quat[:, None], body_quat, obj_quat], axis=1))  # (T, Q, 4)
    rows[:, layout.num_lin :] = quats.reshape(t, -1)
    return rows


class MotionLibrary:
    """All clips of a corpus on ``device`` as packed tensors; see the module docstring for semantics.

    Attributes: ``num_clips``, ``clip_names``, ``clip_length_s (C,)``, ``clip_fps (C,)``,
    ``clip_num_frames (C,)``, ``clip_category (C,) long``, ``clip_source (C,) long``, ``source_names``,
    ``source_weights``, ``clip_weights (C,)`` (sampling probabilities), ``clip_scene_ids``, ``scene_ids``,
    ``clip_scene_index (C,)``, ``clip_object_assets``, ``clip_texts``, ``clip_text_embedding (C, 384)`` (zero rows
    where a clip has none), ``max_objects``, ``tracking_body_names``, ``split``, ``excluded_heldout`` (names of
    reserved held-out clips this library left out).
    """

    tracking_body_names: tuple[str, ...] = TRACKING_BODIES

    def __init__(
        self,
        corpus: str | Path | Sequence[MotionClip],
        device: str | torch.device = "cpu",
        categories: Sequence[str] | None = None,
        progress: bool = True,
        clip_filter: Callable[[str], bool] | None = None,
        split: str = "train",
    ):
        """``clip_filter(name)`` keeps only the clips it accepts (e.g. the distillation hash split); ``split``
        'train' leaves out the reserved held-out clips, 'real_heldout' keeps only them (module docstring)."""
        self.device = torch.device(device)
        self.split = check_library_split(split)
        self.excluded_heldout: list[str] = []
        clips, clip_source, names, weights = self._load(corpus, categories, progress, clip_filter)
        self.source_names, self.source_weights = names, weights
        self._index_clips(clips, clip_source)
        self._pack(clips, progress)

    # ---------------------------------------------------------------------------------------- loading
    def _load(
        self, corpus, categories, progress, clip_filter=None
    ) -> tuple[list[MotionClip], list[int], list[str], list[float]]:
        if categories is not None:
            for c in categories:
                category_index(c)  # raises on an unknown name
        if isinstance(corpus, (str, Path)):
            sources = discover_sources(corpus)
            total = sum(len(s.files) for s in sources)
            per_source = []
            with tqdm(
                total=total, desc="loading clips", unit="clip", disable=not progress
            ) as bar:  # closed on a refusal
                for s in sources:
                    loaded = []  # (clip, file stem)
                    for f in s.files:
                        cat = peek_category(f) if categories is not None else None
                        if categories is None or cat is None or cat in categories:  # unreadable: load names the error
                            loaded.append((MotionClip.load(f), f.stem))
                        bar.update()
                    per_source.append((s.name, s.weight, loaded, s.heldout))
        else:
            per_source = [("clips", 1.0, [(c, "") for c in corpus], frozenset())]
        clips, clip_source, names, weights = [], [], [], []
        want_reserved = self.split == "real_heldout"
        for name, weight, pairs, held in per_source:
            pairs = [(c, stem) for c, stem in pairs if categories is None or c.category in categories]
            loaded = [c for c, _ in pairs]
            # a heldout entry names a clip (or its file stem, which read_corpus_yaml checks exists)
            reserved = [is_reserved_heldout(c.name, c.source, held, c.joint_pos) or stem in held for c, stem in pairs]
            if not want_reserved:
                self.excluded_heldout += [c.name for c, r in zip(loaded, reserved) if r]
            kept = [
                c
                for c, r in zip(loaded, reserved)
                if r == want_reserved and (clip_filter is None or clip_filter(c.name))
            ]
            if not kept:
                continue
            clip_source += [len(names)] * len(kept)
            clips += kept
            names.append(name)
            weights.append(weight)
        where = corpus if isinstance(corpus, (str, Path)) else "<clips>"
        if not clips:
            raise EmptyCorpusError(
                f"motion corpus {where}: no clips found (categories filter {categories}, split "
                f"{self.split}{', with a clip filter' if clip_filter else ''})"
            )
        if sum(weights) <= 0:
            raise CorpusError(
                f"motion corpus {where}: field 'weight': every source with clips of categories "
                f"{categories} has weight 0 ({names}); give at least one a weight > 0"
            )
        total = sum(weights)
        return clips, clip_source, names, [w / total for w in weights]

    def _index_clips(self, clips: list[MotionClip], clip_source: list[int]) -> None:
        dev = self.device
        self.num_clips = len(clips)
        self.clip_names = [c.name for c in clips]
        self.clip_scene_ids = [c.scene_id for c in clips]
        self.scene_ids = sorted({s for s in self.clip_scene_ids if s})
        self.clip_object_assets = [list(c.object_assets) for c in clips]
        self.clip_texts = [c.text for c in clips]
        from chip.motion.clip import TEXT_DIM

        emb = [c.text_embedding if c.text_embedding.size else np.zeros(TEXT_DIM) for c in clips]
        self.clip_text_embedding = torch.tensor(np.stack(emb), dtype=torch.float32, device=dev)  # (C, 384); 0 = none
        self.max_objects = max(c.num_objects for c in clips)
        lengths = np.array([c.num_frames for c in clips], dtype=np.int64)
        offsets = np.cumsum(lengths) - lengths
        fps = np.array([c.fps for c in clips])
        duration = (lengths - 1) / fps
        source = np.array(clip_source)
        # P(clip) = w_source * duration / source duration (uniform within a source if all have zero length)
        src_dur = np.bincount(source, weights=duration, minlength=len(self.source_names))
        src_cnt = np.bincount(source, minlength=len(self.source_names))
        share = np.where(src_dur[source] > 0, duration / np.maximum(src_dur[source], 1e-12), 1.0 / src_cnt[source])
        prob = np.array(self.source_weights)[source] * share
        self.clip_weights = torch.tensor(prob / prob.sum(), dtype=torch.float32, device=dev)  # (C,)
        self.clip_num_frames = torch.tensor(lengths, device=dev)  # (C,) long
        self.clip_offsets = torch.tensor(offsets, device=dev)  # (C,) long
        self.clip_fps = torch.tensor(fps, dtype=torch.float32, device=dev)  # (C,)
        self.clip_length_s = torch.tensor(duration, dtype=torch.float32, device=dev)  # (C,)
        self.clip_category = torch.tensor([category_index(c.category) for c in clips], device=dev)  # (C,) long
        self.clip_source = torch.tensor(source, device=dev)  # (C,) long
        scene_of = {s: i for i, s in enumerate(self.scene_ids)}
        self.clip_scene_index = torch.tensor([scene_of.get(s, -1) for s in self.clip_scene_ids], device=dev)
        self.num_frames = int(lengths.sum())
        # per-clip lookup tables for query: one gather each (float64 holds frame offsets exactly)
        table = np.stack([offsets, lengths - 1, fps, duration], axis=1)
        self._clip_table = torch.tensor(table, dtype=torch.float64, device=dev)  # (C, 4)
        self._clip_labels = torch.stack([self.clip_scene_index, self.clip_category], dim=1)  # (C, 2) long

    def _pack(self, clips: list[MotionClip], progress: bool) -> None:
        layout = self._layout = _Layout(self.max_objects)
        track = torch.as_tensor(body_indices(TRACKING_BODIES), device=self.device)
        packed = np.empty((self.num_frames, layout.width), dtype=np.float32)
        with tqdm(total=self.num_frames, desc="forward kinematics", unit="frame", disable=not progress) as bar:
            row, start = 0, 0
            while start < len(clips):  # chunks of whole clips, ~FK_FRAMES_PER_CHUNK frames each
                end, frames = start, 0
                while end < len(clips) and (end == start or frames + clips[end].num_frames <= FK_FRAMES_PER_CHUNK):
                    frames += clips[end].num_frames
                    end += 1
                qpos = torch.from_numpy(np.concatenate([c.qpos() for c in clips[start:end]]))
                pos, quat = fk_torch(qpos.to(self.device, torch.float64))
                pos = pos[:, track].double().cpu().numpy()  # (frames, 14, 3)
                quat = quat[:, track].double().cpu().numpy()  # (frames, 14, 4)
                local = 0
                for clip in clips[start:end]:
                    t = clip.num_frames
                    rows = _clip_rows(clip, pos[local : local + t], quat[local : local + t], layout, self.max_objects)
                    packed[row : row + t] = rows
                    row, local = row + t, local + t
                bar.update(frames)
                start = end
        self.frames = torch.from_numpy(packed).to(self.device)  # (F, width) float32

    # ---------------------------------------------------------------------------------------- batched API
    def sample(self, n: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` (clip id (n,) long, start time (n,) s): clip by source weight and duration, time uniform."""
        dev = generator.device if generator is not None else self.device  # a generator may live elsewhere
        weights = self.clip_weights if dev == self.device else self.clip_weights.to(dev)
        clip_ids = torch.multinomial(weights, n, replacement=True, generator=generator).to(self.device)
        u = torch.rand(n, generator=generator, device=dev).to(self.device)
        return clip_ids, u * self.clip_length_s[clip_ids]

    def is_finished(self, clip_ids: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
        """(B,) bool: ``times`` reached the clip's last frame (t >= length - one frame period)."""
        return times >= self.clip_length_s[clip_ids] - 1.0 / self.clip_fps[clip_ids]

    def query(self, clip_ids: torch.Tensor, times: torch.Tensor) -> MotionFrame:
        """Interpolated reference for clips (B,) long at times (B,) seconds (clamped to the clip).

        About 20 tensor ops for the whole batch: one gather of both neighbour frames, one lerp over all
        columns, then the quaternion block renormalised (nlerp; stored quaternions are sign-continuous).
        """
        layout, b = self._layout, clip_ids.shape[0]
        info = self._clip_table[clip_ids]  # (B, 4) offset, last frame, fps, length
        t = torch.minimum(times.double().clamp_min(0.0), info[:, 3])
        u = t * info[:, 2]  # (B,) fractional frame
        k = torch.minimum(u.floor(), info[:, 1])
        alpha = (u - k).float().clamp_(0.0, 1.0).unsqueeze(1)  # (B, 1)
        i0 = (info[:, 0] + k).long()
        i1 = i0 + (k < info[:, 1]).long()
        f = self.frames[torch.stack([i0, i1])]  # (2, B, width)
        x = torch.lerp(f[0], f[1], alpha)  # (B, width)
        quat = x[:, layout.num_lin :].view(b, -1, 4)
        quat = quat / torch.linalg.vector_norm(quat, dim=-1, keepdim=True)  # (B, Q, 4)
        out = {name: x[:, sl].view(b, *shape) for name, (sl, shape) in layout.slices.items()}
        out["object_active"] = out["object_active"] > 0.5
        out["root_quat"] = quat[:, 0]
        out["body_quat"] = quat[:, 1 : 1 + NUM_TRACK]
        out["object_quat"] = quat[:, 1 + NUM_TRACK :]
        labels = self._clip_labels[clip_ids]  # (B, 2)
        out["scene_index"], out["category"] = labels[:, 0], labels[:, 1]
        return MotionFrame(**{f.name: out[f.name] for f in fields(MotionFrame)})

    @property
    def categories(self) -> tuple[str, ...]:
        return CATEGORIES
