"""Deterministic clip splits by name: a clip is held out iff a hash of its name falls below the fraction.

Stable across machines, Python versions and corpus orderings (SHA-256, not ``hash()``), and monotone in the
fraction: raising it only moves clips from train to held-out.
"""

from __future__ import annotations

import hashlib

SPLITS = ("all", "train", "heldout")


def heldout_score(name: str) -> float:
    """A uniform-looking number in [0, 1) fixed by the clip name."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "big") / 2.0**64


def is_heldout(name: str, fraction: float) -> bool:
    return heldout_score(name) < fraction


def split_filter(split: str, fraction: float):
    """``clip_filter`` for ``MotionLibrary``: None for 'all', else train / held-out membership."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"held-out fraction must be in [0, 1), got {fraction}")
    if split == "all":
        return None
    held = split == "heldout"
    return lambda name: is_heldout(name, fraction) == held
