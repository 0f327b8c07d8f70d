"""Data-parallel training on one host with ``torch.distributed``: NCCL on ``cuda:LOCAL_RANK``, gloo on CPU.

Launch with ``torchrun --nproc_per_node=N scripts/train.py ...``: torchrun sets ``RANK``, ``LOCAL_RANK``,
``WORLD_SIZE``, ``MASTER_ADDR`` and ``MASTER_PORT``; without them (a plain ``python``) everything here is the
single-process no-op. Each rank runs its own env on its own device, seeded ``seed + rank``; the algorithms
average gradients (``all_reduce_gradients``) and start from rank 0's weights (``broadcast_parameters``); only
the main process (``is_main_process``) logs and writes checkpoints. No imports from ``chip`` (stages reuse it).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

import torch
import torch.distributed as dist


class DistributedError(RuntimeError):
    """A bad multi-process launch (env vars, device, backend)."""


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the launch: ``rank`` (global), ``local_rank`` (device index), ``world_size``."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _int_env(env: Mapping[str, str], name: str, default: int | None) -> int:
    raw = env.get(name)
    if raw is None:
        if default is None:
            raise DistributedError(
                f"WORLD_SIZE={env.get('WORLD_SIZE')} but {name} is not set; launch with "
                "`torchrun --nproc_per_node=N scripts/train.py ...` (it sets RANK, LOCAL_RANK)"
            )
        return default
    try:
        return int(raw)
    except ValueError:
        raise DistributedError(f"env var {name}={raw!r} is not an integer (torchrun sets it)") from None


def dist_info(env: Mapping[str, str] | None = None) -> DistInfo:
    """Rank, local rank and world size from torchrun's env vars (defaults: one process), validated."""
    env = os.environ if env is None else env
    world = _int_env(env, "WORLD_SIZE", 1)
    if world < 1:
        raise DistributedError(f"WORLD_SIZE={world}: expected >= 1")
    if world == 1:
        return DistInfo(0, _int_env(env, "LOCAL_RANK", 0), 1)
    rank, local = _int_env(env, "RANK", None), _int_env(env, "LOCAL_RANK", None)
    if not 0 <= rank < world:
        raise DistributedError(f"RANK={rank} is outside [0, WORLD_SIZE={world})")
    if not 0 <= local <= rank:
        raise DistributedError(f"LOCAL_RANK={local} must be in [0, RANK={rank}] (one host: LOCAL_RANK == RANK)")
    return DistInfo(rank, local, world)


def device_for_rank(device: str, info: DistInfo | None = None) -> str:
    """The torch device of this rank for the requested ``device`` ('auto', 'cpu', 'cuda', 'cuda:K').

    'auto' and 'cuda' give ``cuda:LOCAL_RANK`` ('auto' falls back to 'cpu' without CUDA); an explicit
    'cuda:K' must equal ``cuda:LOCAL_RANK`` in a multi-process run.
    """
    info = dist_info() if info is None else info
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if not device.startswith("cuda"):
        return device
    if device == "cuda":
        device = f"cuda:{info.local_rank}"
    elif info.is_distributed and device != f"cuda:{info.local_rank}":
        raise DistributedError(
            f"device={device} but this process has LOCAL_RANK={info.local_rank}; pass "
            "device=cuda (or auto): each rank then uses cuda:LOCAL_RANK"
        )
    index = torch.device(device).index or 0
    if torch.cuda.is_available() and index >= torch.cuda.device_count():
        raise DistributedError(
            f"{device} (LOCAL_RANK={info.local_rank}) does not exist: {torch.cuda.device_count()} CUDA device(s) "
            f"visible (CUDA_VISIBLE_DEVICES={os.environ.get('CUDA_VISIBLE_DEVICES')}); use --nproc_per_node <= "
            f"{torch.cuda.device_count()}"
        )
    return device


def backend_for(device: str) -> str:
    """'nccl' for a CUDA device, 'gloo' for the CPU; raises if this torch build lacks it."""
    backend = "nccl" if device.startswith("cuda") else "gloo"
    available = dist.is_available() and (dist.is_nccl_available() if backend == "nccl" else dist.is_gloo_available())
    if not available:
        raise DistributedError(
            f"device={device} needs the torch.distributed '{backend}' backend, which this torch "
            f"build ({torch.__version__}) does not have"
        )
    return backend


def init_process_group(device: str, info: DistInfo | None = None) -> bool:
    """Join the process group for ``device`` (nccl on cuda, gloo on cpu); returns True if this call created it.

    A no-op for one process or when a group already exists (its backend must fit ``device``).
    """
    info = dist_info() if info is None else info
    if not info.is_distributed:
        return False
    backend = backend_for(device)
    if dist.is_initialized():
        if dist.get_backend() != backend or dist.get_world_size() != info.world_size:
            raise DistributedError(
                f"a '{dist.get_backend()}' process group of size {dist.get_world_size()} exists; "
                f"device={device} with WORLD_SIZE={info.world_size} needs '{backend}'"
            )
        return False
    missing = [k for k in ("MASTER_ADDR", "MASTER_PORT") if k not in os.environ]
    if missing:
        raise DistributedError(f"WORLD_SIZE={info.world_size} but {', '.join(missing)} not set; launch with torchrun")
    if backend == "nccl":
        torch.cuda.set_device(torch.device(device))
    dist.init_process_group(backend=backend, rank=info.rank, world_size=info.world_size)
    return True


def destroy_process_group() -> None:
    """Leave the process group (no-op if none)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


@contextlib.contextmanager
def process_group(device: str, info: DistInfo | None = None) -> Iterator[DistInfo]:
    """``init_process_group`` for the block; destroys the group on exit if this block created it."""
    info = dist_info() if info is None else info
    created = init_process_group(device, info)
    try:
        yield info
    finally:
        if created:
            destroy_process_group()


def is_distributed() -> bool:
    """True inside an initialised process group of more than one process."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def world_size() -> int:
    return dist.get_world_size() if is_distributed() else 1


def is_main_process() -> bool:
    """True on rank 0 (and in a single process): the one that logs and writes files."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank() == 0
    return dist_info().is_main


def seed_for_rank(seed: int, info: DistInfo | None = None) -> int:
    """``seed + rank``: every rank samples different episodes (the weights are broadcast from rank 0)."""
    return seed + (dist_info() if info is None else info).rank


def broadcast_parameters(module: torch.nn.Module, src: int = 0) -> None:
    """Copy ``src``'s parameters and buffers (e.g. normaliser statistics) into every rank's ``module``."""
    if not is_distributed():
        return
    for tensor in module.state_dict(keep_vars=True).values():
        dist.broadcast(tensor.data, src=src)


def all_reduce_gradients(params: Iterable[torch.nn.Parameter]) -> None:
    """Average ``.grad`` over the ranks in place (one flat all-reduce per dtype/device).

    Parameters without a gradient are skipped, so every rank must have the same set of gradients.
    """
    if not is_distributed():
        return
    groups: dict[tuple, list[torch.Tensor]] = {}
    for p in params:
        if p.grad is not None:
            groups.setdefault((p.grad.dtype, p.grad.device), []).append(p.grad)
    n = dist.get_world_size()
    for grads in groups.values():
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        flat /= n
        offset = 0
        for g in grads:
            g.copy_(flat[offset : offset + g.numel()].view_as(g))
            offset += g.numel()


def all_reduce_mean(values: Mapping[str, float], device: str | torch.device = "cpu") -> dict[str, float]:
    """The mean of each scalar over the ranks (e.g. a loss dict, so rank 0 logs the global value)."""
    if not is_distributed() or not values:
        return dict(values)
    t = torch.tensor([float(v) for v in values.values()], dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return dict(zip(values, (t / dist.get_world_size()).tolist(), strict=True))


def global_mean_std(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and unbiased std of all elements of ``x`` over all ranks (``x.mean()``, ``x.std()`` in one process)."""
    if not is_distributed():
        return x.mean(), x.std()
    x64 = x.double()
    stats = torch.stack([x64.sum(), torch.tensor(float(x.numel()), dtype=torch.float64, device=x.device)])
    dist.all_reduce(stats, op=dist.ReduceOp.SUM)
    mean = stats[0] / stats[1]
    sq = (x64 - mean).square().sum()
    dist.all_reduce(sq, op=dist.ReduceOp.SUM)
    return mean.to(x.dtype), (sq / (stats[1] - 1)).sqrt().to(x.dtype)
