"""The command interface the env core and the terms use, as typed protocols (no string-keyed inputs).

``Command``: what the core calls (``chip.envs.core.Env``). ``TrackingCommand``: the typed properties the
Stage-I terms (``chip.envs.tracking.terms``) read; ``GoalCommand``: those the Stage-III task terms
(``chip.envs.tasks.terms``) read. ``metrics`` stays a flat ``{name: (N, ...)}`` view of the same tensors for
logs and evaluation loops (``Env.last_errors``, ``chip.eval.tasks``), never a term input.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

from chip.envs.tracking.rewards import TrackingErrors

__all__ = ["Command", "GoalCommand", "TrackingCommand", "TrackingErrors"]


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


@runtime_checkable
class GoalCommand(Command, Protocol):
    """The typed inputs of the Stage-III task terms. Per step (set by ``compute_metrics``, for the step just
    simulated): the distances, events and the phase it started in; per refresh (``next_target``): the goal tensor;
    per episode (``resample``): the furniture and the object; fixed (``bind``): the PD gains. N envs, L = 30 bodies, K
    furniture slots, J = 29 joints."""

    uses_objects: bool  # one of env.objects per env (a relocation phase)
    phase: torch.Tensor  # (N,) long: the phase of the next step (this step's switch applied); observations
    step_phase: torch.Tensor  # (N,) long: the phase this step started in (gates the phase's rewards)
    nav_distance: torch.Tensor  # (N,) planar base → navigation goal [m]
    nav_distance_prev: torch.Tensor  # (N,) the same, one step earlier (the improvement reward)
    in_nav_region: torch.Tensor  # (N,) bool: nav_distance < nav_radius
    nav_radius: torch.Tensor  # (N,) navigation success radius [m]
    object_distance: torch.Tensor  # (N,) 3-D object → its target [m] (0 without an object)
    object_distance_prev: torch.Tensor  # (N,) the same, one step earlier
    nav_success: torch.Tensor  # (N,) bool: the navigation region reached for the first time this episode
    reloc_success: torch.Tensor  # (N,) bool: the object held within the success radius for hold_s
    fallen: torch.Tensor  # (N,) bool: the base below fall_height
    scene_force: torch.Tensor  # (N, L) contact force of each body against furniture [N]
    box_pos: torch.Tensor  # (N, K, 3) furniture boxes of each env's room
    box_half: torch.Tensor  # (N, K, 3) half sizes
    box_yaw: torch.Tensor  # (N, K)
    box_valid: torch.Tensor  # (N, K) bool
    object_index: torch.Tensor  # (N,) long index into env.objects (-1: none)
    kp: torch.Tensor  # (J,) PD stiffness
    kd: torch.Tensor  # (J,) PD damping
    effort: torch.Tensor  # (J,) torque limits

    def object_pose(self) -> tuple[torch.Tensor, torch.Tensor]: ...  # (N, 3), (N, 4) world; zeros / identity

    goal: torch.Tensor  # (N, 10) padded goal of each env's phase, built once per refresh by next_target
