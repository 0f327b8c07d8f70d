"""The config entry of one reward, termination or observation term (bound by ``chip.envs.terms``).

Its own module, below the term binding and the term modules, so that both import it and neither imports the
other. The entry holds its term's function as ``"module:function"`` (what a saved config records); a function
given here is stored so, and ``chip.envs.terms`` resolves the string once, when an env binds its config.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


def func_ref(func: Callable) -> str:
    """``"module:qualname"`` of a module-level function (a lambda or local function has none)."""
    ref = f"{func.__module__}:{func.__qualname__}"
    if "<" in ref:
        raise ValueError(f"term function {ref}: define it at module level (a saved config names it)")
    return ref


@dataclass
class TermConfig:
    """One configured term: its function ``func(env, **params)``, reward weight and params."""

    func: str | None = None  # "module:function", or the function itself (stored as its reference)
    weight: float = 1.0  # rewards only: contribution Δt · weight · term
    params: dict[str, Any] = field(default_factory=dict)
    history_length: int = 0  # observations only: H > 0 = the last H values, oldest first, flattened (H·size)
    noise: float = 0.0  # observations only: n > 0 adds U(-n, n) to each value (before the history)

    def __post_init__(self) -> None:
        if callable(self.func):
            self.func = func_ref(self.func)
