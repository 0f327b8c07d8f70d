"""Stage-I motion-tracking env: the env core (``chip.envs.core.Env``) + ``MotionCommand`` + the Stage-I terms.

One control step (50 Hz): PD targets ``q_default + s·(τ_max/k_p)·u`` (``chip.envs.actions``) → ``sim.step()`` (4
physics steps) →
advance the clip time → reward r^E and kinematic early termination against the reference frame at the new
time → reference-state initialisation (RSI) of the finished worlds → observations with the *next* reference
frame (the core's step contract). Contact history H for P_contact: the 4 physics substeps of the control step
(the simulator reports the max over the substeps).
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict

from chip.envs.commands.motion import MotionCommand, object_slot_table
from chip.envs.common_terms import skill_observations
from chip.envs.core import ACTION_CLIP, OBS_CLIP, Env
from chip.envs.tracking.config import TrackingEnvConfig
from chip.models.actor_critic import ACTOR_GROUPS, CRITIC_GROUPS  # the Stage-I actor's and critic's groups

OBS_GROUPS = ("proprio", "reference", "object", "privileged")

__all__ = ["ACTION_CLIP", "ACTOR_GROUPS", "CRITIC_GROUPS", "OBS_CLIP", "OBS_GROUPS", "TrackingEnv", "object_slot_table"]


class TrackingEnv(Env):
    """``Env(cfg, MotionCommand(library))``: batched Stage-I tracking of ``library``'s clips.

    Only construction and the motion command's state as attributes (``lib``, ``clip_ids``, ``times``, ...);
    everything else is the core's. ``context`` = (schema, bps, horizon_s) and ``history`` H > 0 add the prior's
    observation groups ``proprio_history`` (H s^prop frames) and ``context`` (``chip.envs.tracking.context``).
    """

    def __init__(
        self,
        cfg: TrackingEnvConfig,
        library,
        num_envs: int,
        device: str = "cpu",
        seed: int = 0,
        context=None,
        history: int = 0,
    ):
        when = cfg.terminations.get("object_position")
        if when is not None and when.params.get("when", "present") not in ("present", "active"):
            raise ValueError(
                f"env.terminations.object_position.params.when={when.params['when']!r}; expected 'present' or 'active'"
            )
        if context is not None:
            if history < 1:
                raise ValueError(f"a tracking env with the prior's context needs history >= 1, got {history}")
            cfg = copy.copy(cfg)
            cfg.observations = {**cfg.observations, **skill_observations(history)}
        command = MotionCommand(library, obs_objects=cfg.obs_objects, scene_boxes=cfg.scene_boxes, context=context)
        super().__init__(cfg, command, num_envs, device, seed)

    lib = property(lambda self: self.command.lib)
    clip_ids = property(lambda self: self.command.clip_ids)
    times = property(lambda self: self.command.times)
    present = property(lambda self: self.command.present)
    object_assets = property(lambda self: self.command.object_assets)
    num_objects = property(lambda self: self.command.num_objects)
    track_ids = property(lambda self: self.command.track_ids)
    _ref_next = property(lambda self: self.target)

    def reset_envs(self, env_ids: torch.Tensor, clip_ids=None, times=None) -> None:
        """RSI of ``env_ids`` at ``clip_ids``/``times`` (default ``library.sample``)."""
        super().reset_envs(env_ids, clip_ids=clip_ids, times=times)

    def reset_to(self, env_ids: torch.Tensor, clip_ids: torch.Tensor, times: torch.Tensor) -> TensorDict:
        """Start ``env_ids`` at given clips and times (evaluation); returns the new observations."""
        self.reset_envs(env_ids, clip_ids, times)
        self._refresh()
        return self._obs
