"""Config validation shared by every stage: ``ConfigError`` and ``check_fields`` (type and bound per field).

The stages' typed schemas live in ``chip.stages.config``; this module imports nothing of ``chip``.
"""

from __future__ import annotations

import math


class ConfigError(ValueError):
    """A config value is out of range; the message names the field and what was expected."""


def _get(cfg, dotted: str):
    for key in dotted.split("."):
        cfg = cfg[key]
    return cfg


def check_fields(cfg, what: str, rules: dict[str, tuple[type, str, float]]) -> None:
    """Raise ``ConfigError`` for the first field not of ``type`` or not ``op`` (">=" or ">") its bound."""
    for name, (kind, op, bound) in rules.items():
        v = _get(cfg, name)
        typed = (isinstance(v, int) if kind is int else isinstance(v, (int, float)) and math.isfinite(v))
        if isinstance(v, bool) or not typed or not (v >= bound if op == ">=" else v > bound):
            num = "an integer" if kind is int else "a finite number"
            raise ConfigError(f"{what}: field '{name}': expected {num} {op} {bound}, got {v!r}")
