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


def _holds(v, op: str, bound) -> bool:
    if op == "in":  # open interval (lo, hi)
        return bound[0] < v < bound[1]
    return v >= bound if op == ">=" else v > bound


# a config number beyond this overflows float32 once squared (a value loss of 1e20-scaled rewards is inf)
MAX_MAGNITUDE = 1e12
SEED_RANGE = (0, 2**63 - 1)  # torch.manual_seed takes < 2**64 and numpy no negatives; seed + iteration stays in range


def _numbers(node, prefix: str = ""):
    """(dotted name, value) of every leaf of a plain config (dicts and lists)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _numbers(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(node, (list, tuple)):
        for i, v in enumerate(node):
            yield from _numbers(v, f"{prefix}[{i}]")
    else:
        yield prefix, node


def check_numbers(cfg, what: str) -> None:
    """Raise ``ConfigError`` for a ``seed`` outside ``SEED_RANGE`` or any float that is NaN, inf or of magnitude
    over ``MAX_MAGNITUDE`` (a reward weight or PPO coefficient of 1e308 overflows to inf in the first update)."""
    from omegaconf import DictConfig, OmegaConf

    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)
    for name, v in _numbers(cfg):
        if name.split(".")[-1] == "seed" and not isinstance(v, bool) and isinstance(v, int):
            if not SEED_RANGE[0] <= v <= SEED_RANGE[1]:
                raise ConfigError(f"{what}: field '{name}': expected an integer in [0, 2**63 - 1], got {v}")
        elif isinstance(v, float) and not (math.isfinite(v) and abs(v) <= MAX_MAGNITUDE):
            raise ConfigError(
                f"{what}: field '{name}': expected a finite number of magnitude <= {MAX_MAGNITUDE:g} "
                f"(beyond it float32 arithmetic overflows), got {v!r}"
            )


def check_fields(cfg, what: str, rules: dict[str, tuple[type, str, float]]) -> None:
    """Raise ``ConfigError`` for the first field not of ``type`` or not ``op`` its bound: ">=", ">" a number, or
    "in" an open interval ``(lo, hi)``; then for any seed or float of ``cfg`` out of range (``check_numbers``)."""
    for name, (kind, op, bound) in rules.items():
        v = _get(cfg, name)
        typed = isinstance(v, int) if kind is int else isinstance(v, (int, float)) and math.isfinite(v)
        if isinstance(v, bool) or not typed or not _holds(v, op, bound):
            num = "an integer" if kind is int else "a finite number"
            want = f"in ({bound[0]}, {bound[1]})" if op == "in" else f"{op} {bound}"
            raise ConfigError(f"{what}: field '{name}': expected {num} {want}, got {v!r}")
    check_numbers(cfg, what)


def check_choice(cfg, what: str, name: str, choices) -> None:
    """Raise ``ConfigError`` unless field ``name`` is one of ``choices``."""
    v = _get(cfg, name)
    if v not in choices:
        raise ConfigError(f"{what}: field '{name}': expected one of {list(choices)}, got {v!r}")


def bare_argument_error(argv: list[str]) -> str | None:
    """For a Hydra CLI's ``argv`` (without the program): the one-line error for an argument that is not
    ``key=value`` (typically the tail of an unquoted path with spaces), or None if every argument is fine.

    ``corpus=/data/my clips`` reaches the program as ``corpus=/data/my`` and ``clips``; Hydra's own message
    ("missing EQUAL at '<EOF>'") does not say to quote the path.
    """
    for i, arg in enumerate(argv):
        if arg.startswith("-") or "=" in arg or (i > 0 and argv[i - 1].startswith("-") and "=" not in argv[i - 1]):
            continue  # an override, a flag, or a flag's value (--cfg job, -cn NAME)
        prev = argv[i - 1] if i > 0 and "=" in argv[i - 1] else None
        if prev is not None:
            key, value = prev.split("=", 1)
            return (
                f"argument {arg!r} is not key=value; if it belongs to {prev!r} (a path with spaces), quote "
                f"it: {key}='{value} {arg}'"
            )
        return f"argument {arg!r} is not key=value (Hydra overrides look like expert=trashcan)"
    return None


def key_value_args(argv: list[str], defaults: dict[str, str | None]) -> dict[str, str | None]:
    """``defaults`` updated with the ``key=value`` arguments ``argv`` of a plain script (no Hydra); a ``ConfigError``
    (one line) for an argument without ``=`` or with a key not in ``defaults``. The value is everything after the
    first ``=``; a repeated key keeps its last value."""
    args = dict(defaults)
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep or key not in defaults:
            raise ConfigError(f"argument {arg!r}: expected one of {[f + '=...' for f in defaults]}")
        args[key] = value
    return args


def typed_config(cls, node):
    """The dataclass ``cls`` from a config node (a dict or ``DictConfig``) merged over its defaults (OmegaConf's
    type checks: a wrong field or value is an error naming it)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(cls), node))
