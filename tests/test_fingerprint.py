"""The corpus content hash (chip/motion/fingerprint.py) and the hold's check of the host corpus against it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from chip.motion.fingerprint import corpus_fingerprint, recorded_fingerprint
from chip.motion.procedural import corpus
from chip.pipeline.hold import CorpusMismatch, HoldConfig, check_corpus, start

COUNTS = {"trashcan": 2, "locomotion": 1}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("fp")
    corpus.build_corpus(root / "w1", workers=1, counts=COUNTS)
    corpus.build_corpus(root / "w2", workers=2, counts=COUNTS)
    return root


def test_builds_with_different_worker_counts_have_one_hash(built):
    a, b = corpus_fingerprint(built / "w1"), corpus_fingerprint(built / "w2")
    assert a == b and a.startswith("sha256:")
    assert recorded_fingerprint(built / "w1") == a  # make_data stored it in stats.json


def test_one_changed_value_or_missing_clip_changes_the_hash(built, tmp_path):
    ref = corpus_fingerprint(built / "w1")
    c = tmp_path / "c"
    shutil.copytree(built / "w1", c)
    clip = sorted((c / "trashcan").glob("*.npz"))[0]
    with np.load(clip) as z:
        arrays = {k: z[k].copy() for k in z.files}
    key = sorted(k for k, v in arrays.items() if v.dtype.kind == "f")[0]
    arrays[key].flat[0] += 1e-6
    np.savez(clip, **arrays)
    assert corpus_fingerprint(c) != ref
    clip.unlink()
    assert corpus_fingerprint(c) != ref


def test_hold_refuses_a_host_corpus_that_is_not_the_given_one(built, tmp_path):
    good = corpus_fingerprint(built / "w1")
    assert check_corpus(built / "w1", good) == good
    with pytest.raises(CorpusMismatch, match="is not the expected"):
        check_corpus(built / "w1", "sha256:" + "0" * 64)
    # a corpus gathered from parts of two builds: its stats.json no longer describes it
    mixed = tmp_path / "mixed"
    shutil.copytree(built / "w1", mixed)
    shutil.rmtree(mixed / "locomotion")
    with pytest.raises(CorpusMismatch, match="differs from its stats.json"):
        check_corpus(mixed, "")
    cfg = HoldConfig(repo=tmp_path, hold_dir=tmp_path / "hold", experts=("hsi",), corpus=mixed, corpus_hash=good)
    with pytest.raises(CorpusMismatch):
        start(cfg)
    assert not (tmp_path / "hold" / "hold.json").exists()  # nothing started
    assert json.loads((mixed / "stats.json").read_text())["content_hash"] == good
