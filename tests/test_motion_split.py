"""Held-out clip split: deterministic, disjoint, monotone, and applied by MotionLibrary."""

from __future__ import annotations

import pytest

from chip.motion.library import EmptyCorpusError, MotionLibrary
from chip.motion.split import heldout_score, is_heldout, split_filter
from chip.motion.synthetic import write_synthetic_corpus


def test_split_is_a_fixed_fraction_and_monotone():
    names = [f"clip_{i:05d}" for i in range(4000)]
    held = [n for n in names if is_heldout(n, 0.1)]
    assert 0.08 < len(held) / len(names) < 0.12
    assert set(held) <= {n for n in names if is_heldout(n, 0.2)}  # raising the fraction only adds
    assert heldout_score("clip_00000") == heldout_score("clip_00000")
    train, test = split_filter("train", 0.1), split_filter("heldout", 0.1)
    assert all(train(n) != test(n) for n in names) and split_filter("all", 0.1) is None
    with pytest.raises(ValueError, match="split must be one of"):
        split_filter("val", 0.1)


def test_library_keeps_only_the_split(tmp_path):
    corpus = write_synthetic_corpus(tmp_path, ("locomotion",), 12, 1.0)
    everything = MotionLibrary(corpus, progress=False)
    frac = 0.5
    held = MotionLibrary(corpus, progress=False, clip_filter=split_filter("heldout", frac))
    train = MotionLibrary(corpus, progress=False, clip_filter=split_filter("train", frac))
    assert sorted(held.clip_names + train.clip_names) == sorted(everything.clip_names)
    assert not set(held.clip_names) & set(train.clip_names)
    assert held.clip_names == [n for n in everything.clip_names if heldout_score(n) < frac]
    with pytest.raises(EmptyCorpusError, match="clip filter"):
        MotionLibrary(corpus, progress=False, clip_filter=lambda name: False)
