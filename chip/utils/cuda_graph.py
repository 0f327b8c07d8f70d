"""Capture a no-argument torch function as one CUDA graph and replay it (cuts ~1000 kernel launches per env
step to one graph launch).

The function must only read fixed buffers (tensors updated in place between calls) and return tensors; the
returned objects are the graph's static outputs, overwritten by every replay — consumers that keep a value
across calls must clone it. On CPU, or with ``enabled=False``, the function simply runs eagerly.
``static_outputs=True`` reproduces the graph's output semantics eagerly (results copied into the same buffers
on every call), so the aliasing contract can be tested on CPU.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable

import torch


def _clone_tree(x):
    if isinstance(x, torch.Tensor):
        return x.clone()
    if isinstance(x, dict):
        return {k: _clone_tree(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return type(x)(_clone_tree(v) for v in x)
    if dataclasses.is_dataclass(x):
        return dataclasses.replace(x, **{f.name: _clone_tree(getattr(x, f.name)) for f in dataclasses.fields(x)})
    return x


def _copy_tree(dst, src) -> None:
    if isinstance(dst, torch.Tensor):
        dst.copy_(src)
    elif isinstance(dst, dict):
        for k in dst:
            _copy_tree(dst[k], src[k])
    elif isinstance(dst, (tuple, list)):
        for d, s in zip(dst, src):
            _copy_tree(d, s)
    elif dataclasses.is_dataclass(dst):
        for f in dataclasses.fields(dst):
            _copy_tree(getattr(dst, f.name), getattr(src, f.name))


class GraphedFn:
    """``fn()`` captured on its first call (after a warm-up on a side stream), replayed on later calls."""

    def __init__(
        self, fn: Callable[[], object], device: str, enabled: bool = True, warmup: int = 2, static_outputs: bool = False
    ) -> None:
        self.fn = fn
        self.enabled = enabled and str(device).startswith("cuda")
        self.static_outputs = static_outputs
        self.warmup = warmup
        self.graph: torch.cuda.CUDAGraph | None = None
        self.out = None

    def __call__(self):
        if not self.enabled:
            if not self.static_outputs:
                return self.fn()
            result = self.fn()
            if self.out is None:
                self.out = _clone_tree(result)
            else:
                _copy_tree(self.out, result)
            return self.out
        if self.graph is None:
            try:
                self._capture()
            except RuntimeError as e:  # an op that cannot be captured: keep working, eagerly
                warnings.warn(
                    f"CUDA graph capture of {getattr(self.fn, '__name__', self.fn)} failed ({e}); running eagerly",
                    stacklevel=2,
                )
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
