"""An observation term's history (mjlab's ``history_length``): the core keeps the last H values of a term with
``TermConfig.history_length = H`` and hands them out flattened, oldest first, the current value last."""

from __future__ import annotations

import torch


def push_frame(hist: torch.Tensor, frame: torch.Tensor, stepped: torch.Tensor, started: torch.Tensor) -> torch.Tensor:
    """History (N, H, P), oldest first, after one refresh: envs in ``stepped`` (N,) bool drop their oldest frame
    and append ``frame`` (N, P); envs in ``started`` (N,) bool (a new episode) restart with ``frame`` H times."""
    pushed = torch.where(stepped[:, None, None], torch.cat((hist[:, 1:], frame[:, None]), 1), hist)
    return torch.where(started[:, None, None], frame[:, None].expand_as(hist), pushed)


class FrameHistory:
    """The last ``length`` frames of each env. ``__call__(frame, episode_length)`` is called at every observation
    refresh: an env whose episode length changed since the last call stepped (push), one at length 0 just
    started (fill); a refresh without a step (``reset_and_observe``, a CUDA-graph warm-up) pushes nothing. The
    buffers are allocated at the first call and updated in place afterwards (CUDA-graph safe)."""

    def __init__(self, length: int) -> None:
        if length < 1:
            raise ValueError(f"history length must be >= 1, got {length}")
        self.length = length
        self.hist: torch.Tensor | None = None  # (N, H, P)
        self.seen: torch.Tensor | None = None  # (N,) episode length at the last refresh

    def __call__(self, frame: torch.Tensor, episode_length: torch.Tensor) -> torch.Tensor:
        """(N, H·P) flattened history including ``frame`` (N, P) of this refresh."""
        if self.hist is None:
            self.hist = frame[:, None].repeat(1, self.length, 1)
            self.seen = episode_length.clone()
        else:
            self.hist.copy_(push_frame(self.hist, frame, episode_length != self.seen, episode_length == 0))
            self.seen.copy_(episode_length)
        return self.hist.flatten(1)
