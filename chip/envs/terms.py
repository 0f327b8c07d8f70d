"""Reward, termination and observation terms, each bound from its config entry, which holds its function.

A term is a function ``func(env, **params)`` and one config entry holding it (as mjlab's term configs do):

    def stand_height(env, sigma: float) -> torch.Tensor:  # (N,)
        return rbf(env.sim.root_pos[:, 2] - env.command.height, sigma)

    rewards = {"stand_height": TermConfig(stand_height, weight=1.0, params={"sigma": 0.1})}

The entry stores the function as ``"module:function"`` (``chip.envs.term_config``), so a saved or YAML config
names it; ``bind_*`` resolves it once. No table to register in: the key is the term's name (logs, schema).

The env core evaluates the configured terms in config order and logs each one (``Reward/<name>``,
``Termination/<name>``) without further wiring. An observation group ``{term: TermConfig}`` concatenates its
terms in order; a term with ``noise = n`` gets U(-n, n) added, one with ``history_length = H`` gives its last
H values, oldest first, flattened (as mjlab's ``history_length``; the core keeps them, ``chip.envs.history``).
A term's width is read from its first value (the env's first refresh, before any step), as mjlab's
observation manager does: no separate width function to keep in step with the term.
Terms are thin adapters: they read the env and the command's typed properties (``chip.envs.commands.base``)
and call pure tensor functions (e.g. ``chip.envs.tracking.rewards``), which stay testable without an env.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from chip.envs.history import FrameHistory
from chip.envs.term_config import TermConfig


def resolve_func(ref: str | None, where: str) -> Callable:
    """The function named by ``"module:function"`` (the config entry ``where`` holds it)."""
    module, _, name = (ref or "").partition(":")
    if not module or not name:
        raise ValueError(f"{where}.func={ref!r}: expected the term's function as 'module:function'")
    try:
        obj = importlib.import_module(module)
        for part in name.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"{where}.func={ref!r} does not resolve: {e}") from None
    if not callable(obj):
        raise ValueError(f"{where}.func={ref!r} is not a function")
    return obj


@dataclass
class BoundTerm:
    """A term's function bound to its config entry."""

    name: str
    func: Callable
    weight: float
    params: dict[str, Any]
    history: FrameHistory | None = None  # observations with a history_length
    noise: float = 0.0  # observations: U(-noise, noise) added to each value

    def __call__(self, env):
        value = self.func(env, **self.params)
        if self.noise:
            value = value + (2.0 * torch.rand_like(value) - 1.0) * self.noise
        return value if self.history is None else self.history(value, env.episode_length_buf)


def _bind(kind: str, key: str, c: TermConfig, **kw) -> BoundTerm:
    return BoundTerm(key, resolve_func(c.func, f"{kind}.{key}"), float(c.weight), dict(c.params), **kw)


def bind_rewards(cfg: dict[str, TermConfig]) -> list[BoundTerm]:
    return [_bind("rewards", k, c) for k, c in cfg.items()]


def bind_terminations(cfg: dict[str, TermConfig]) -> list[BoundTerm]:
    return [_bind("terminations", k, c) for k, c in cfg.items()]


@dataclass
class ObservationGroup:
    """Named observation terms concatenated in order; each term's width (``sizes``): from its first value."""

    name: str
    terms: list[BoundTerm]
    sizes: list[int] | None = None  # per term (H × its width with a history); set by the first call

    @property
    def size(self) -> int:
        if self.sizes is None:
            raise RuntimeError(f"observation group {self.name!r}: its width is known after the first refresh")
        return sum(self.sizes)

    def __call__(self, env) -> torch.Tensor:
        parts = [t(env) for t in self.terms]  # each (N, width)
        if self.sizes is None:
            self.sizes = [int(p.shape[-1]) for p in parts]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


def bind_observations(cfg: dict[str, dict[str, TermConfig]]) -> dict[str, ObservationGroup]:
    """Observation groups ``{group: {term: TermConfig}}``; a term with ``history_length`` H > 0 gives its
    last H values (``chip.envs.history.FrameHistory``), H times its width."""
    groups = {}
    for group, terms in cfg.items():
        if not terms:
            raise ValueError(f"observations.{group}: a group needs at least one term")
        bound = []
        for k, c in terms.items():
            where, h = f"observations.{group}.{k}", c.history_length
            if not isinstance(h, int) or isinstance(h, bool) or h < 0:
                raise ValueError(f"{where}.history_length: expected an integer >= 0, got {h!r}")
            if not c.noise >= 0:
                raise ValueError(f"{where}.noise: expected >= 0, got {c.noise!r}")
            bound.append(
                _bind(f"observations.{group}", k, c, history=FrameHistory(h) if h else None, noise=float(c.noise))
            )
        groups[group] = ObservationGroup(group, bound)
    return groups


def obs_schema(groups: dict[str, ObservationGroup]) -> dict[str, dict]:
    """The checkpointed layout ``{group: {"terms": [names], "size": int}}``."""
    return {g.name: {"terms": [t.name for t in g.terms], "size": g.size} for g in groups.values()}


def weighted_sum(terms: list[BoundTerm], values: list[torch.Tensor], dt: float, zeros: torch.Tensor):
    """r = Σ_k Δt w_k term_k (N,) and each contribution Δt w_k term_k (N,), keyed by term name; ``zeros``
    (N,) is the reward of an env without reward terms."""
    contrib = {t.name: (dt * t.weight) * v for t, v in zip(terms, values)}
    return (torch.stack(list(contrib.values()), dim=0).sum(0) if contrib else zeros), contrib
