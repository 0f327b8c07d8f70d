"""The command interface the env core and the terms use, as typed protocols (no string-keyed inputs).

``Command``: what the core calls (``chip.envs.core.Env``). ``TrackingCommand``: the typed properties the
Stage-I terms (``chip.envs.tracking.terms``) read. ``metrics`` stays a flat ``{name: (N, ...)}`` view for logs
and evaluation loops (``Env.last_errors``), never a term input.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

from chip.envs.tracking.rewards import TrackingErrors

__all__ = ["Command", "TrackingCommand", "TrackingErrors"]


@runtime_checkable
class Command(Protocol):
    """What the env core calls, in this order (``chip.envs.core`` step contract)."""

    metrics: dict[str, torch.Tensor]  # this step's per-env values for logs and evaluation (not term inputs)

    def world_config(self, cfg, device: str): ...  # -> chip.sim.WorldConfig: objects, furniture slots
    def bind(self, env) -> None: ...  # after the sim exists: tables and buffers on env.device
    def resample(self, env_ids: torch.Tensor, **args) -> dict[str, torch.Tensor]: ...  # state for sim.reset
    def advance(self, dt: float) -> None: ...  # after each sim step
    def next_target(self): ...  # what the next action should reach (inside a CUDA graph)
    def compute_metrics(self, target) -> None: ...  # errors of the current state vs target
    def metrics_log(self) -> dict[str, torch.Tensor]: ...  # {name: scalar tensor}, logged every step
    def finished(self) -> torch.Tensor: ...  # (N,) bool: the command ran out (a bootstrapped time-out)


@runtime_checkable
class TrackingCommand(Command, Protocol):
    """The typed inputs of the Stage-I terms (set by ``compute_metrics`` / ``next_target``)."""

    obs_objects: int  # K object slots in the observation

    @property
    def raw_errors(self) -> TrackingErrors: ...  # rewards (a failed world's NaN is zeroed by the core)
    @property
    def errors(self) -> TrackingErrors: ...  # NaN-free: terminations
    @property
    def object_active(self) -> torch.Tensor: ...  # (N, M) bool m_o of the target frame
    @property
    def object_present(self) -> torch.Tensor: ...  # (N, M) bool the clip has the object
    @property
    def anchor_z(self) -> torch.Tensor: ...  # (N,) pelvis height
    @property
    def ref_anchor_z(self) -> torch.Tensor: ...  # (N,) reference pelvis height
    @property
    def target_next(self): ...  # MotionFrame at t + Δt (observations)
