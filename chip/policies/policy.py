"""``Policy``: a Stage-I actor rebuilt from its checkpoint alone (config + observation layout), no env."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from chip.models.actor_critic import ACTOR_GROUPS, ActorConfig, stage1_actor
from chip.robot import g1
from chip.utils.checkpoint import CheckpointError, load_checkpoint
from chip.utils.kinds import STAGE1_KIND


def group_sizes(ckpt: dict, path: str | Path) -> dict[str, int]:
    """Width of every observation group a checkpoint was trained on (its ``obs_schema``)."""
    if "obs_schema" not in ckpt:
        raise CheckpointError(
            f"checkpoint {path}: field 'obs_schema' missing; expected {{group: {{'terms': [...], 'size': int}}}}"
        )
    schema = ckpt["obs_schema"]
    try:
        return {g: int(spec["size"]) for g, spec in schema.items()}
    except (AttributeError, KeyError, TypeError, ValueError):
        raise CheckpointError(
            f"checkpoint {path}: field 'obs_schema' is {schema!r}; expected {{group: {{'terms': [...], 'size': int}}}}"
        ) from None


class Policy:
    """A deterministic-by-default actor: ``act(obs)`` maps an observation ``TensorDict`` to actions (N, 29)."""

    def __init__(
        self, actor: torch.nn.Module, obs_groups: tuple[str, ...], obs_sizes: dict[str, int], name: str = ""
    ) -> None:
        self.actor = actor.eval()
        self.obs_groups = tuple(obs_groups)
        self.obs_sizes = {g: obs_sizes[g] for g in self.obs_groups}
        self.name = name

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu", name: str = "") -> Policy:
        """The Stage-I actor (with its observation normaliser) of checkpoint ``path`` (``policy.pt`` or
        ``model_N.pt``)."""
        ckpt = load_checkpoint(path, STAGE1_KIND, map_location=device)
        if "actor_state_dict" not in ckpt:
            raise CheckpointError(f"checkpoint {path}: field 'actor_state_dict' missing")
        sizes = group_sizes(ckpt, path)
        missing = [g for g in ACTOR_GROUPS if g not in sizes]
        if missing:
            raise CheckpointError(
                f"checkpoint {path}: observation groups {missing} missing from its layout "
                f"{sizes}; the Stage-I actor reads {list(ACTOR_GROUPS)}"
            )
        saved = ckpt.get("config", {}).get("ppo", {})
        fields = {f.name for f in dataclasses.fields(ActorConfig)}
        net = OmegaConf.merge(OmegaConf.structured(ActorConfig), {k: v for k, v in saved.items() if k in fields})
        actor = stage1_actor(sizes, net, g1.NUM_JOINTS)
        try:
            actor.load_state_dict(ckpt["actor_state_dict"], strict=True)
        except RuntimeError as e:
            raise CheckpointError(
                f"checkpoint {path}: 'actor_state_dict' does not fit the actor its config "
                f"describes ({str(e).splitlines()[0]})"
            ) from e
        return cls(actor.to(device), ACTOR_GROUPS, sizes, name or ckpt.get("config", {}).get("expert", ""))

    @torch.inference_mode()
    def act(self, obs: TensorDict, deterministic: bool = True) -> torch.Tensor:
        """Actions (N, 29): the Gaussian mean if ``deterministic``, else a sample."""
        return self.actor(obs, stochastic_output=not deterministic)

    __call__ = act  # drop-in for callables (chip.eval.tracking.evaluate_tracking)

    def reset(self, dones: torch.Tensor | None = None) -> None:
        """Clear recurrent state of the envs in ``dones`` (N,) bool; a no-op for the MLP actor."""
        self.actor.reset(dones)
