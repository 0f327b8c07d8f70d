"""The held-out split cannot leak (issue 29 §3): misspelt held-out names, unreadable corpus.yaml, duplicate
sources, renamed copies of held-out clips, and the eval message for a folder of only held-out clips."""

from __future__ import annotations

import dataclasses
import os

import pytest
import yaml

from chip.motion import split
from chip.motion.library import CorpusError, EmptyCorpusError, MotionLibrary
from chip.motion.split import trajectory_digest
from tests.test_motion_library import _clip


def _corpus(root, sources, clips=("a",)):
    for d in clips:
        for i in range(2):
            _clip(31 + 10 * i, 1 + i).save(root / d / f"{d}_{i}.npz")
    (root / "corpus.yaml").write_text(yaml.safe_dump({"sources": sources}))


def test_a_heldout_name_that_names_no_clip_is_refused(tmp_path):
    _corpus(tmp_path, [{"name": "a", "path": "a/", "heldout": ["a_1"]}])
    lib = MotionLibrary(tmp_path, "cpu", progress=False)
    assert lib.num_clips == 1 and lib.excluded_heldout == ["c2"]
    _corpus(tmp_path, [{"name": "a", "path": "a/", "heldout": ["a_l"]}])  # misspelt
    with pytest.raises(CorpusError, match=r"sources\[0\]\.heldout.*\['a_l'\] name no clip of 'a/'"):
        MotionLibrary(tmp_path, "cpu", progress=False)


@pytest.mark.parametrize("kind", ["directory", "dangling symlink"])
def test_a_corpus_yaml_that_is_not_a_file_is_refused(tmp_path, kind):
    _corpus(tmp_path, [{"name": "a", "path": "a/", "heldout": ["a_1"]}])
    (tmp_path / "corpus.yaml").unlink()
    if kind == "directory":
        (tmp_path / "corpus.yaml").mkdir()
    else:
        os.symlink(tmp_path / "gone.yaml", tmp_path / "corpus.yaml")
    with pytest.raises(CorpusError, match="corpus.yaml: exists but is not a readable file"):
        MotionLibrary(tmp_path, "cpu", progress=False)


@pytest.mark.parametrize("paths", [("a/", "a"), (".", "a/")])
def test_duplicate_sources_are_refused(tmp_path, paths):
    _corpus(tmp_path, [{"name": f"s{i}", "path": p} for i, p in enumerate(paths)])
    with pytest.raises(CorpusError, match=r"sources\[1\]\.path.*shares 2 clip\(s\) with sources\[0\]"):
        MotionLibrary(tmp_path, "cpu", progress=False)


def test_a_renamed_copy_of_a_heldout_clip_without_provenance_is_still_held_out(tmp_path, monkeypatch):
    clip = _clip(41, 7)
    monkeypatch.setattr(split, "HELDOUT_CONTENT", frozenset({trajectory_digest(clip.joint_pos)}))
    dataclasses.replace(clip, name="innocent_walk", source="").save(tmp_path / "a" / "innocent_walk.npz")
    _clip(51, 8).save(tmp_path / "a" / "other.npz")
    (tmp_path / "corpus.yaml").write_text(yaml.safe_dump({"sources": [{"name": "a", "path": "a/"}]}))
    train = MotionLibrary(tmp_path, "cpu", progress=False)
    assert train.clip_names == ["c8"] and train.excluded_heldout == ["innocent_walk"]
    held = MotionLibrary(tmp_path, "cpu", progress=False, split="real_heldout")
    assert held.clip_names == ["innocent_walk"]


def test_the_five_reserved_clips_have_five_distinct_digests():
    assert len(split.HELDOUT_CONTENT) == len(split.HELDOUT_CLIPS) == 5
    assert all(len(d) == 32 and int(d, 16) >= 0 for d in split.HELDOUT_CONTENT)


def test_eval_on_a_folder_of_only_heldout_clips_names_the_split(tmp_path, monkeypatch):
    from chip.stages.stage1 import load_library

    clip = _clip(41, 7)
    monkeypatch.setattr(split, "HELDOUT_CONTENT", frozenset({trajectory_digest(clip.joint_pos)}))
    clip.save(tmp_path / "held.npz")
    with pytest.raises(EmptyCorpusError, match="reserved held-out clip.*split=real_heldout"):
        load_library(str(tmp_path), "locomotion", "cpu")
    assert load_library(str(tmp_path), "locomotion", "cpu", split="real_heldout").num_clips == 1
