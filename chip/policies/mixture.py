"""``ExpertMixture``: the Stage-II teacher; each env acts through the Stage-I expert of its clip's category."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict import TensorDict

from chip.motion.categories import CATEGORY_TABLE, EXPERTS
from chip.policies.policy import Policy
from chip.utils.checkpoint import CheckpointError


def check_finite_weights(module, path, name: str) -> None:
    """Raise ``CheckpointError`` naming the file and the tensors when a teacher holds NaN/inf weights or
    normaliser statistics (a teacher that would label every state with garbage)."""
    bad = [
        k
        for k, v in module.state_dict().items()
        if torch.is_tensor(v) and v.is_floating_point() and not bool(torch.isfinite(v).all())
    ]
    if bad:
        raise CheckpointError(
            f"checkpoint {path} of expert '{name}': non-finite values in {bad[:5]}"
            f"{' …' if len(bad) > 5 else ''}; retrain or restore that expert"
        )


class ExpertMixture:
    """Per-env routing to experts: one batched ``Policy.act`` per expert over the envs assigned to it."""

    def __init__(self, experts: Mapping[str, Policy]) -> None:
        if not experts:
            raise ValueError("ExpertMixture needs at least one expert")
        self.names = tuple(experts)
        self.experts = tuple(experts.values())
        self.obs_groups = tuple(dict.fromkeys(g for p in self.experts for g in p.obs_groups))

    @classmethod
    def from_checkpoints(cls, paths: Mapping[str, str | Path], device: str = "cpu") -> ExpertMixture:
        """Load ``{expert: checkpoint path}``; a missing file raises naming the file and the expert."""
        experts = {}
        for name, path in paths.items():
            if name not in EXPERTS:
                raise KeyError(f"unknown expert {name!r}; available experts: {sorted(EXPERTS)}")
            if not Path(path).is_file():
                raise FileNotFoundError(
                    f"checkpoint of expert '{name}' not found: {path} (train it with "
                    f"`python scripts/train.py stage=1 expert={name}`)"
                )
            policy = Policy.from_checkpoint(path, device)
            check_finite_weights(policy.actor, path, name)
            if policy.name and policy.name != name:
                raise CheckpointError(f"checkpoint {path} is the Stage-I '{policy.name}' expert, given as '{name}'")
            experts[name] = policy
        return cls(experts)

    @classmethod
    def from_dir(
        cls, root: str | Path, experts: tuple[str, ...] = tuple(EXPERTS), device: str = "cpu", file: str = "policy.pt"
    ) -> ExpertMixture:
        """Load ``root/<expert>/<file>`` for every expert (e.g. ``checkpoints/``)."""
        return cls.from_checkpoints({e: Path(root) / e / file for e in experts}, device)

    def expert_index(self, category: torch.Tensor) -> torch.Tensor:
        """Index into ``names`` (N,) long of each env's expert, from its clip category ids (N,) long."""
        lut = [self.names.index(c.expert) if c.expert in self.names else -1 for c in CATEGORY_TABLE]
        idx = torch.tensor(lut, dtype=torch.long, device=category.device)[category]
        if bool((idx < 0).any()):
            cats = sorted({CATEGORY_TABLE[int(c)].name for c in category[idx < 0]})
            need = sorted({CATEGORY_TABLE[int(c)].expert for c in category[idx < 0]})
            raise KeyError(f"categories {cats} need experts {need}, not in this mixture {list(self.names)}")
        return idx

    @torch.inference_mode()
    def act(self, obs: TensorDict, expert_index: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """Actions (N, 29): env i acts through ``experts[expert_index[i]]`` (expert_index (N,) long)."""
        if bool(((expert_index < 0) | (expert_index >= len(self.experts))).any()):
            raise IndexError(f"expert_index must lie in [0, {len(self.experts)}) for experts {list(self.names)}")
        out = None
        for k, policy in enumerate(self.experts):
            ids = (expert_index == k).nonzero(as_tuple=True)[0]  # (n_k,)
            if ids.numel() == 0:
                continue
            a = policy.act(obs[ids], deterministic)  # (n_k, 29)
            if out is None:
                out = a.new_zeros(expert_index.shape[0], a.shape[-1])  # (N, 29)
            out[ids] = a
        return out

    def reset(self, dones: torch.Tensor | None = None) -> None:
        for p in self.experts:
            p.reset(dones)
