"""Capture a no-argument torch function as one CUDA graph and replay it (cuts ~1000 kernel launches per env
step to one graph launch).

The function must only read fixed buffers (tensors updated in place between calls) and return tensors; the
returned objects are the graph's static outputs, overwritten by every replay — consumers that keep a value
across calls must clone it. On CPU, or with ``enabled=False``, the function simply runs eagerly.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch


class GraphedFn:
    """``fn()`` captured on its first call (after a warm-up on a side stream), replayed on later calls."""

    def __init__(self, fn: Callable[[], object], device: str, enabled: bool = True, warmup: int = 2) -> None:
        self.fn = fn
        self.enabled = enabled and str(device).startswith("cuda")
        self.warmup = warmup
        self.graph: torch.cuda.CUDAGraph | None = None
        self.out = None

    def __call__(self):
        if not self.enabled:
            return self.fn()
        if self.graph is None:
            try:
                self._capture()
            except RuntimeError as e:  # an op that cannot be captured: keep working, eagerly
                warnings.warn(f"CUDA graph capture of {getattr(self.fn, '__name__', self.fn)} failed "
                              f"({e}); running eagerly", stacklevel=2)  # fmt: skip
                self.enabled, self.graph = False, None
                torch.cuda.synchronize()
                return self.fn()
            return self.out
        self.graph.replay()
        return self.out

    def _capture(self) -> None:
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):
            for _ in range(self.warmup):
                self.fn()
        torch.cuda.current_stream().wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            self.out = self.fn()
        self.graph = graph
        graph.replay()  # capture does not execute: produce this call's outputs
