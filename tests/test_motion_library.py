"""Motion library: exact and interpolated queries against stored frames and C MuJoCo, sampling weights, corpora."""

from __future__ import annotations

import os

import mujoco
import numpy as np
import pytest
import torch
import yaml

from chip.motion.categories import CATEGORIES, CATEGORY_OBJECT
from chip.motion.clip import MotionClip
from chip.motion.library import MotionLibrary
from chip.robot import g1
from chip.utils.rotations_np import quat_from_axis_angle, quat_mul, quat_slerp

FPS = 50.0
TRACK = g1.body_indices(g1.TRACKING_BODIES)
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _clip(frames: int, seed: int, category="locomotion", objects=0, scene="", fps=FPS) -> MotionClip:
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    w = rng.normal(size=3)
    root_quat = quat_mul(quat_from_axis_angle(w / np.linalg.norm(w), 0.9 * t), np.array([1.0, 0, 0, 0]))
    obj = {}
    if objects:
        obj = dict(
            object_names=tuple(f"o{i}" for i in range(objects)),
            object_assets=(CATEGORY_OBJECT.get(category, "box"),) * objects,
            object_pos=rng.normal(size=(objects, 1, 3)) + 0.3 * t[None, :, None],
            object_quat=np.stack([quat_from_axis_angle(np.array([0, 0, 1.0]), 0.5 * t + i) for i in range(objects)]),
            object_active=np.stack([np.arange(frames) % 4 < 2] * objects),
        )
    return MotionClip(
        fps=fps,
        category=category,
        scene_id=scene,
        name=f"c{seed}",
        root_pos=np.stack([0.7 * t, np.sin(t), 0.75 + 0.05 * np.cos(2 * t)], axis=1) + rng.normal(size=3),
        root_quat=root_quat,
        joint_pos=g1.DEFAULT_JOINT_POS + 0.4 * np.sin(3 * t[:, None] + rng.uniform(0, 6, 29)),
        **obj,
    )


def _mj_bodies(clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    model = g1.load_model()
    data = mujoco.MjData(model)
    pos, quat = [], []
    for q in clip.qpos():
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        pos.append(data.xpos[1:][TRACK].copy())
        quat.append(data.xquat[1:][TRACK].copy())
    return np.array(pos), np.array(quat)


@pytest.fixture(scope="module")
def clips():
    return [
        _clip(30, 0),
        _clip(45, 1, category="trashcan", objects=1, scene="room_003"),
        _clip(1, 2, category="scene", scene="room_001"),  # single frame
        _clip(20, 3, category="woodchair", objects=2, fps=30.0),
    ]


@pytest.fixture(scope="module")
def lib(clips):
    return MotionLibrary(clips, "cpu", progress=False)


def test_metadata(lib, clips):
    assert lib.num_clips == 4 and lib.max_objects == 2 and lib.num_frames == 96
    assert lib.clip_names == ["c0", "c1", "c2", "c3"]
    assert lib.scene_ids == ["room_001", "room_003"]
    assert lib.clip_scene_ids == ["", "room_003", "room_001", ""]
    assert lib.clip_object_assets == [[], ["trashcan"], [], ["woodchair", "woodchair"]]
    assert lib.clip_category.tolist() == [CATEGORIES.index(c.category) for c in clips]
    np.testing.assert_allclose(lib.clip_length_s.numpy(), [29 / 50, 44 / 50, 0.0, 19 / 30], rtol=1e-6)
    assert lib.tracking_body_names == g1.TRACKING_BODIES


@pytest.mark.parametrize("device", DEVICES)
def test_query_at_frame_times_returns_stored_frames(clips, device):
    lib = MotionLibrary(clips, device, progress=False)
    for cid, clip in enumerate(clips):
        k = np.arange(clip.num_frames)
        fr = lib.query(
            torch.full((len(k),), cid, device=device), torch.tensor(k / clip.fps, dtype=torch.float32, device=device)
        )
        np.testing.assert_allclose(fr.root_pos.cpu().numpy(), clip.root_pos, atol=2e-5)
        np.testing.assert_allclose(fr.joint_pos.cpu().numpy(), clip.joint_pos, atol=2e-5)
        np.testing.assert_allclose(np.abs(np.sum(fr.root_quat.cpu().numpy() * clip.root_quat, -1)), 1, atol=1e-5)
        ref_pos, ref_quat = _mj_bodies(clip)  # C MuJoCo on the stored qpos
        np.testing.assert_allclose(fr.body_pos.cpu().numpy(), ref_pos, atol=2e-5)
        np.testing.assert_allclose(np.abs(np.sum(fr.body_quat.cpu().numpy() * ref_quat, -1)), 1, atol=1e-5)
        if clip.num_frames > 2:  # interior velocities: central differences of C MuJoCo positions
            ref_vel = (ref_pos[2:] - ref_pos[:-2]) * clip.fps / 2
            np.testing.assert_allclose(fr.body_lin_vel.cpu().numpy()[1:-1], ref_vel, atol=1e-4)
            ref_jv = (clip.joint_pos[2:] - clip.joint_pos[:-2]) * clip.fps / 2
            np.testing.assert_allclose(fr.joint_vel.cpu().numpy()[1:-1], ref_jv, atol=1e-4)
        o = clip.num_objects
        np.testing.assert_allclose(fr.object_pos.cpu().numpy()[:, :o], clip.object_pos.transpose(1, 0, 2), atol=2e-5)
        np.testing.assert_array_equal(fr.object_active.cpu().numpy()[:, :o], clip.object_active.T)
        # padded object slots: origin, identity, inactive
        assert not fr.object_active[:, o:].any() and (fr.object_pos[:, o:] == 0).all()
        assert (fr.object_quat[:, o:, 0] == 1).all()
        assert (fr.category == CATEGORIES.index(clip.category)).all()
        want_scene = lib.scene_ids.index(clip.scene_id) if clip.scene_id else -1
        assert (fr.scene_index == want_scene).all()


def test_query_between_frames_interpolates(lib, clips):
    clip, cid, a = clips[1], 1, 0.25
    k = np.arange(clip.num_frames - 1)
    fr = lib.query(torch.full((len(k),), cid), torch.tensor((k + a) / clip.fps, dtype=torch.float32))
    lerp = lambda x: (1 - a) * x[:-1] + a * x[1:]  # noqa: E731
    np.testing.assert_allclose(fr.root_pos.numpy(), lerp(clip.root_pos), atol=2e-5)
    np.testing.assert_allclose(fr.joint_pos.numpy(), lerp(clip.joint_pos), atol=2e-5)
    ref_pos, ref_quat = _mj_bodies(clip)
    np.testing.assert_allclose(fr.body_pos.numpy(), lerp(ref_pos), atol=2e-5)
    slerp = quat_slerp(ref_quat[:-1], ref_quat[1:], np.full(ref_quat[:-1].shape[:-1], a))
    np.testing.assert_allclose(np.abs(np.sum(fr.body_quat.numpy() * slerp, -1)), 1, atol=1e-6)  # nlerp ~ slerp
    root = quat_slerp(clip.root_quat[:-1], clip.root_quat[1:], np.full(len(k), a))
    np.testing.assert_allclose(np.abs(np.sum(fr.root_quat.numpy() * root, -1)), 1, atol=1e-6)
    np.testing.assert_array_equal(fr.object_active[:, 0].numpy(), clip.object_active[0, :-1])  # nearest frame
    np.testing.assert_allclose(torch.linalg.vector_norm(fr.body_quat, dim=-1).numpy(), 1.0, atol=1e-6)


def test_times_clamped_and_finished(lib, clips):
    ids = torch.tensor([0, 0, 1, 2, 3])
    times = torch.tensor([-1.0, 100.0, 0.0, 5.0, 19 / 30 - 0.5 / 30])
    fr = lib.query(ids, times)
    np.testing.assert_allclose(fr.root_pos[0].numpy(), clips[0].root_pos[0], atol=1e-5)
    np.testing.assert_allclose(fr.root_pos[1].numpy(), clips[0].root_pos[-1], atol=1e-5)
    np.testing.assert_allclose(fr.root_pos[3].numpy(), clips[2].root_pos[0], atol=1e-5)
    assert lib.is_finished(ids, times).tolist() == [False, True, False, True, True]
    assert lib.is_finished(torch.tensor([0]), torch.tensor([28 / 50 - 0.001])).tolist() == [False]


def _write_corpus(root, specs):
    """specs: {source dir: [(frames, category), ...]}; clips written with MotionClip.save."""
    for d, items in specs.items():
        for i, (frames, cat) in enumerate(items):
            _clip(frames, 10 * len(d) + i, category=cat).save(root / d / f"clip_{i}.npz")


def test_sampling_matches_source_weights_and_durations(tmp_path):
    # source a: clips of 1 s and 3 s (weight 0.2); source b: one 2 s clip (weight 0.8)
    _write_corpus(tmp_path, {"a": [(51, "locomotion"), (151, "locomotion")], "b/deep": [(101, "scene")]})
    (tmp_path / "corpus.yaml").write_text(
        yaml.safe_dump(
            {"sources": [{"name": "a", "path": "a", "weight": 0.2}, {"name": "b", "path": "b/", "weight": 0.8}]}
        )
    )
    lib = MotionLibrary(tmp_path, "cpu", progress=False)
    assert lib.source_names == ["a", "b"] and lib.clip_source.tolist() == [0, 0, 1]
    gen = torch.Generator().manual_seed(0)
    n = 200_000
    ids, times = lib.sample(n, generator=gen)
    freq = torch.bincount(ids, minlength=3).double() / n
    np.testing.assert_allclose(freq.numpy(), [0.05, 0.15, 0.8], atol=0.005)  # 5 sigma ~ 0.004
    frac = times / lib.clip_length_s[ids]
    assert (frac >= 0).all() and (frac < 1).all()
    assert abs(frac.mean().item() - 0.5) < 0.005 and abs(frac.var().item() - 1 / 12) < 0.002  # uniform
    if torch.cuda.is_available():  # a CPU generator with a CUDA library still works
        cuda_lib = MotionLibrary(tmp_path, "cuda", progress=False)
        ids_c, _ = cuda_lib.sample(7, generator=torch.Generator().manual_seed(3))
        assert ids_c.device.type == "cuda"
    again = lib.sample(5, generator=torch.Generator().manual_seed(3))
    assert torch.equal(again[0], lib.sample(5, generator=torch.Generator().manual_seed(3))[0])

    only_scene = MotionLibrary(tmp_path / "corpus.yaml", "cpu", categories=["scene"], progress=False)
    assert only_scene.num_clips == 1 and only_scene.source_weights == [1.0]
    assert (only_scene.sample(10)[0] == 0).all()


def test_directory_without_yaml_is_one_source(tmp_path):
    _write_corpus(tmp_path, {"x": [(11, "locomotion")], "y": [(31, "scene")]})
    lib = MotionLibrary(tmp_path, "cpu", progress=False)
    assert lib.num_clips == 2 and len(lib.source_names) == 1
    np.testing.assert_allclose(lib.clip_weights.numpy(), [0.2 / 0.8, 0.6 / 0.8], rtol=1e-6)  # by duration
    with pytest.raises(ValueError, match="no clips"):
        MotionLibrary(tmp_path, "cpu", categories=["largetable"], progress=False)
    with pytest.raises(KeyError, match="dance"):
        MotionLibrary(tmp_path, "cpu", categories=["dance"], progress=False)


def test_bad_yaml_is_reported(tmp_path):
    _write_corpus(tmp_path, {"a": [(11, "locomotion")]})
    bad = tmp_path / "c.yaml"
    bad.write_text(yaml.safe_dump({"sources": [{"name": "a", "path": "a", "weight": -1}]}))
    with pytest.raises(ValueError, match=r"sources\[0\].weight"):
        MotionLibrary(bad, "cpu", progress=False)
    bad.write_text(yaml.safe_dump({"sources": [{"name": "a", "path": "missing/"}]}))
    with pytest.raises(FileNotFoundError, match="missing"):
        MotionLibrary(bad, "cpu", progress=False)
    bad.write_text("sources: 3")
    with pytest.raises(ValueError, match="'sources'"):
        MotionLibrary(bad, "cpu", progress=False)


def test_symlinked_subdirectory_followed_inside_the_corpus_refused_outside(tmp_path):
    from chip.motion.library import CorpusError

    corpus = tmp_path / "corpus"
    _write_corpus(
        corpus,
        {"store/a": [(11, "locomotion"), (21, "locomotion")], "c": [(51, "locomotion")], "b": [(31, "locomotion")]},
    )
    (corpus / "linked").symlink_to(corpus / "store" / "a", target_is_directory=True)  # inside: followed
    (corpus / "store" / "a" / "loop").symlink_to(corpus / "store", target_is_directory=True)  # cycle: walked once
    (corpus / ".hidden").mkdir()
    _clip(5, 1).save(corpus / ".hidden" / "skip.npz")
    (corpus / "corpus.yaml").write_text(
        yaml.safe_dump({"sources": [{"name": "l", "path": "linked"}, {"name": "b", "path": "b"}]})
    )
    (corpus / "b" / "more").symlink_to(corpus / "store" / "a", target_is_directory=True)  # the clips of 'l' again
    with pytest.raises(CorpusError, match=r"sources\[1\]\.path.*shares 2 clip\(s\) with sources\[0\] \('l'\)"):
        MotionLibrary(corpus, "cpu", progress=False)
    (corpus / "b" / "more").unlink()
    (corpus / "b" / "more").symlink_to(corpus / "c", target_is_directory=True)  # nested link: followed
    lib = MotionLibrary(corpus, "cpu", progress=False)
    assert lib.clip_num_frames.tolist() == [11, 21, 31, 51] and lib.source_names == ["l", "b"]
    plain = MotionLibrary(corpus / "store", "cpu", progress=False)  # a directory corpus without yaml
    assert plain.clip_num_frames.tolist() == [11, 21]
    outside = tmp_path / "elsewhere"
    _write_corpus(outside, {"x": [(41, "locomotion")]})
    (corpus / "b" / "ext").symlink_to(outside / "x", target_is_directory=True)
    with pytest.raises(CorpusError, match=r"b/ext: symlink resolves to .*elsewhere/x, outside the corpus directory"):
        MotionLibrary(corpus, "cpu", progress=False)
    (corpus / "b" / "ext").unlink()
    (corpus / "b" / "one.npz").symlink_to(outside / "x" / "clip_0.npz")  # a linked clip file: same rule
    with pytest.raises(CorpusError, match="one.npz: symlink resolves to .*outside the corpus"):
        MotionLibrary(corpus, "cpu", progress=False)
    (corpus / "b" / "one.npz").unlink()
    os.mkfifo(corpus / "b" / "pipe.npz")  # refused without opening (which would block)
    with pytest.raises(CorpusError, match="pipe.npz: not a regular file"):
        MotionLibrary(corpus, "cpu", progress=False)


@pytest.mark.parametrize("escape", ["../elsewhere/x", "ABS", "out_link"])
def test_corpus_yaml_paths_may_not_leave_the_corpus(tmp_path, escape):
    from chip.motion.library import CorpusError

    corpus, outside = tmp_path / "corpus", tmp_path / "elsewhere"
    _write_corpus(corpus, {"a": [(11, "locomotion")]})
    _write_corpus(outside, {"x": [(21, "locomotion")]})
    (corpus / "out_link").symlink_to(outside / "x", target_is_directory=True)
    path = str(outside / "x") if escape == "ABS" else escape
    (corpus / "corpus.yaml").write_text(
        yaml.safe_dump({"sources": [{"name": "a", "path": "a"}, {"name": "e", "path": path}]})
    )
    with pytest.raises(
        CorpusError, match=r"corpus.yaml: field 'sources\[1\].path': .* outside the corpus directory"
    ) as e:
        MotionLibrary(corpus, "cpu", progress=False)
    assert "\n" not in str(e.value)
