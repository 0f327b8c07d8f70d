"""Reward, termination and observation terms registered by name and bound to config entries.

A term is one function ``func(env, **params)`` registered under a name, plus one config entry naming it:

    def stand_height(env, sigma: float) -> torch.Tensor:  # (N,)
        return rbf(env.sim.root_pos[:, 2] - env.command.height, sigma)

    register_terms(rewards={"stand_height": stand_height})
    rewards = {"stand_height": TermConfig(weight=1.0, params={"sigma": 0.1})}

Registration is explicit: ``register_terms`` (or the ``reward_term`` / ``termination_term`` /
``observation_term`` decorators, kept for the task modules). The built-in terms, the shared ones of
``chip.envs.common_terms`` and the Stage-I ones of ``chip.envs.tracking.terms``, are registered by
``register_builtin_terms``, which every ``bind_*`` calls first: no env depends on which modules were imported.

The env core evaluates the configured terms in config order and logs each one (``Reward/<name>``,
``Termination/<name>``) without further wiring. An observation term with ``history_length = H`` gives its last
H values, oldest first, flattened (as mjlab's ``history_length``; the core keeps them, ``chip.envs.history``). A
term's width is read from its first value (the env's first refresh, before any step), as mjlab's observation
manager does: no separate width function to keep in step with the term.
Terms are thin adapters: they read the env and the command's typed properties (``chip.envs.commands.base``)
and call pure tensor functions (e.g. ``chip.envs.tracking.rewards``), which stay testable without an env.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from chip.envs.history import FrameHistory
from chip.envs.term_config import TermConfig

REWARD_TERMS: dict[str, Callable[..., torch.Tensor]] = {}
TERMINATION_TERMS: dict[str, Callable[..., torch.Tensor]] = {}
OBSERVATION_TERMS: dict[str, Callable[..., torch.Tensor]] = {}


def _register(table: dict, name: str, value) -> None:
    if name in table and table[name] is not value:
        raise ValueError(f"term {name!r} is registered twice")
    table[name] = value


def reward_term(name: str):
    """Register ``func(env, **params) -> (N,)`` as reward term ``name``."""

    def deco(func):
        _register(REWARD_TERMS, name, func)
        return func

    return deco


def termination_term(name: str):
    """Register ``func(env, **params) -> (N,) bool`` as termination term ``name``."""

    def deco(func):
        _register(TERMINATION_TERMS, name, func)
        return func

    return deco


def observation_term(name: str):
    """Register ``func(env, **params) -> (N, width)`` as observation term ``name``."""

    def deco(func):
        _register(OBSERVATION_TERMS, name, func)
        return func

    return deco


def register_terms(
    rewards: dict[str, Callable] | None = None,
    terminations: dict[str, Callable] | None = None,
    observations: dict[str, Callable] | None = None,
) -> None:
    """Register ``{name: func}`` rewards, terminations and observations (the same function again is a no-op)."""
    for table, terms in ((REWARD_TERMS, rewards), (TERMINATION_TERMS, terminations), (OBSERVATION_TERMS, observations)):
        for name, func in (terms or {}).items():
            _register(table, name, func)


def register_builtin_terms() -> None:
    """Register the shared terms (``chip.envs.common_terms``) and the Stage-I terms; idempotent."""
    from chip.envs import common_terms
    from chip.envs.tracking import terms as tracking

    for module in (common_terms, tracking):
        register_terms(module.REWARDS, module.TERMINATIONS, module.OBSERVATIONS)


def _lookup(table: dict, kind: str, key: str, cfg: TermConfig):
    name = cfg.func or key
    if name not in table:
        raise KeyError(f"unknown {kind} term {name!r} (config entry {key!r}); registered: {sorted(table)}")
    return table[name]


@dataclass
class BoundTerm:
    """A registered function bound to its config entry."""

    name: str
    func: Callable
    weight: float
    params: dict[str, Any]
    history: FrameHistory | None = None  # observations with a history_length

    def __call__(self, env):
        value = self.func(env, **self.params)
        return value if self.history is None else self.history(value, env.episode_length_buf)


def bind_rewards(cfg: dict[str, TermConfig]) -> list[BoundTerm]:
    register_builtin_terms()
    return [BoundTerm(k, _lookup(REWARD_TERMS, "reward", k, c), float(c.weight), dict(c.params)) for k, c in cfg.items()]


def bind_terminations(cfg: dict[str, TermConfig]) -> list[BoundTerm]:
    register_builtin_terms()
    return [BoundTerm(k, _lookup(TERMINATION_TERMS, "termination", k, c), 1.0, dict(c.params)) for k, c in cfg.items()]


@dataclass
class ObservationGroup:
    """Named observation terms concatenated in order; each term's width (``sizes``) is read from its first value."""

    name: str
    terms: list[BoundTerm]
    sizes: list[int] | None = None  # per term (H times the term's width with a history); set by the first call

    @property
    def size(self) -> int:
        if self.sizes is None:
            raise RuntimeError(f"observation group {self.name!r}: its width is known after the env's first refresh")
        return sum(self.sizes)

    def __call__(self, env) -> torch.Tensor:
        parts = [t(env) for t in self.terms]  # each (N, width)
        if self.sizes is None:
            self.sizes = [int(p.shape[-1]) for p in parts]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


def bind_observations(cfg: dict[str, dict[str, TermConfig]]) -> dict[str, ObservationGroup]:
    """Observation groups ``{group: {term: TermConfig}}``; a term with ``history_length`` H > 0 gives its last H
    values (``chip.envs.history.FrameHistory``), H times its width."""
    register_builtin_terms()
    groups = {}
    for group, terms in cfg.items():
        bound = []
        for k, c in terms.items():
            func = _lookup(OBSERVATION_TERMS, "observation", k, c)
            h = c.history_length
            if not isinstance(h, int) or isinstance(h, bool) or h < 0:
                raise ValueError(f"observations.{group}.{k}.history_length: expected an integer >= 0, got {h!r}")
            bound.append(BoundTerm(k, func, 1.0, dict(c.params), FrameHistory(h) if h else None))
        groups[group] = ObservationGroup(group, bound)
    return groups


def obs_schema(groups: dict[str, ObservationGroup]) -> dict[str, dict]:
    """The checkpointed layout ``{group: {"terms": [names], "size": int}}``."""
    return {g.name: {"terms": [t.name for t in g.terms], "size": g.size} for g in groups.values()}


def weighted_sum(terms: list[BoundTerm], values: list[torch.Tensor], dt: float, zeros: torch.Tensor):
    """r = Σ_k Δt w_k term_k (N,) and each contribution Δt w_k term_k (N,), keyed by term name; ``zeros`` (N,) is
    the reward of an env without reward terms."""
    contrib = {t.name: (dt * t.weight) * v for t, v in zip(terms, values)}
    return (torch.stack(list(contrib.values()), dim=0).sum(0) if contrib else zeros), contrib
