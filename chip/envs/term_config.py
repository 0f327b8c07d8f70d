"""The config entry of one reward, termination or observation term (bound by ``chip.envs.terms``).

Its own module, below the registry and the term modules, so that both import it and neither imports the other
at module level (``register_builtin_terms`` imports the built-in term modules when a config is bound).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class TermConfig:
    """One configured term: the registered ``func`` name (default: the entry's key), weight and params."""

    weight: float = 1.0  # rewards only: contribution Δt · weight · term
    params: dict[str, Any] = field(default_factory=dict)
    func: str | None = None
    history_length: int = 0  # observations only: H > 0 = the last H values, oldest first, flattened (H · size)
