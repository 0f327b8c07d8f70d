"""Model configs used directly: defaults without the data-given sizes, filled at build time (issue 20)."""

from __future__ import annotations

import pytest

from chip.models.prior import InteractionPrior, PriorConfig
from chip.models.student import StudentConfig, VQStudent
from chip.models.vq import VQConfig


def test_with_dims_fills_only_the_data_given_sizes():
    s = StudentConfig(encoder_hidden=(8,), decoder_hidden=(8,), vq=VQConfig(n_codes=16, dim=4))
    filled = s.with_dims(obs_dim=12, prop_dim=7)
    assert (filled.obs_dim, filled.prop_dim) == (12, 7) and (s.obs_dim, s.prop_dim) == (0, 0)
    assert filled.vq == s.vq and filled.encoder_hidden == (8,)
    student = VQStudent(filled)
    assert student.encoder[0].in_features == 12 and student.decoder[0].in_features == 7 + 4
    p = PriorConfig(d_model=16, n_layers=1, n_heads=2, d_ff=32, tokenizer_hidden=16).with_dims(7, n_codes=16)
    prior = InteractionPrior(p)
    assert (p.prop_dim, p.n_codes) == (7, 16) and prior.prop_in.in_features == 7
    assert prior.head[-1].out_features == 16
    assert StudentConfig.from_dict(filled.to_dict()) == filled  # the checkpoint round trip


def test_unfilled_sizes_are_refused_in_one_line():
    with pytest.raises(ValueError, match=r"StudentConfig.obs_dim: expected >= 1 .*got 0"):
        VQStudent(StudentConfig())
    with pytest.raises(ValueError, match=r"PriorConfig.prop_dim: expected >= 1 .*got 0"):
        InteractionPrior(PriorConfig())
