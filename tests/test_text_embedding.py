"""Per-clip text embeddings: stored and validated in the clip, gathered by the library (no text model needed)."""

from __future__ import annotations

import numpy as np
import pytest

from chip.motion.clip import TEXT_DIM, MotionClip, MotionFormatError
from chip.motion.library import MotionLibrary
from chip.motion.synthetic import synthetic_clip


def unit(seed: int) -> np.ndarray:
    e = np.random.default_rng(seed).normal(size=TEXT_DIM)
    return e / np.linalg.norm(e)


def test_embedding_round_trips_and_reaches_the_library(tmp_path):
    a = synthetic_clip("locomotion", 1.0, name="a").replace(text="walk", text_embedding=unit(0))
    b = synthetic_clip("locomotion", 1.0, name="b")  # no embedding
    loaded = MotionClip.load(a.save(tmp_path / "a.npz"))
    np.testing.assert_allclose(loaded.text_embedding, unit(0), atol=1e-6)
    assert MotionClip.load(b.save(tmp_path / "b.npz")).text_embedding.shape == (0,)
    lib = MotionLibrary([loaded, b], "cpu", progress=False)
    np.testing.assert_allclose(lib.clip_text_embedding[0].numpy(), unit(0), atol=1e-6)
    assert lib.clip_text_embedding[1].abs().max() == 0 and lib.clip_texts == ["walk", ""]


@pytest.mark.parametrize("bad", [np.ones(10), 2 * unit(1), np.full(TEXT_DIM, np.nan)])
def test_bad_embedding_names_the_field(bad):
    with pytest.raises(MotionFormatError, match="text_embedding"):
        synthetic_clip("locomotion", 1.0).replace(text_embedding=bad)


def test_minilm_encoder_is_semantic_when_installed():
    pytest.importorskip("sentence_transformers", reason="optional extra [text] not installed")
    pytest.importorskip("all_minilm_l6_v2", reason="optional extra [text] not installed")
    from chip.motion.text import TextEncoder

    e = TextEncoder()(["push the trash can forward", "push the trashcan ahead", "sit down on the wooden chair", ""])
    np.testing.assert_allclose(np.linalg.norm(e[:3], axis=1), 1.0, atol=1e-5)
    assert e[0] @ e[1] > e[0] @ e[2] + 0.3  # measured: 0.81 vs ~0.2
    assert not e[3].any()  # empty text: no embedding
