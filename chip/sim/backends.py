"""Which sim backend runs a batch: MuJoCo-Warp (GPU, the reference) or C MuJoCo (CPU)."""

from __future__ import annotations

BACKENDS = ("auto", "warp", "mujoco")


def resolve_backend(backend: str, device: str) -> tuple[str, str]:
    """``(backend, reason)`` for a requested backend ('auto', 'warp', 'mujoco') on ``device``.

    'auto' picks C MuJoCo on the CPU (about 10x faster there than MuJoCo-Warp on warp's CPU device) and
    MuJoCo-Warp on CUDA.
    """
    if backend not in BACKENDS:
        raise ValueError(f"sim_backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "mujoco" and device != "cpu":
        raise ValueError(f"sim_backend='mujoco' runs on the CPU only, got device={device!r}; use 'warp' or 'auto'")
    if backend != "auto":
        return backend, "requested"
    if device == "cpu":
        return "mujoco", "auto: C MuJoCo on the CPU (faster than MuJoCo-Warp on warp's CPU device)"
    return "warp", "auto: MuJoCo-Warp on CUDA"


def make_simulator(world, num_worlds: int, device: str = "cpu", backend: str = "auto", **kwargs):
    """A ``WarpSimulator`` (warp) or ``MujocoSimulator`` for ``world``; ``kwargs`` as ``WarpSimulator``."""
    name, _ = resolve_backend(backend, device)
    if name == "mujoco":
        from chip.sim.mujoco_backend import MujocoSimulator

        return MujocoSimulator(world, num_worlds, device=device, **kwargs)
    from chip.sim.simulator import WarpSimulator

    return WarpSimulator(world, num_worlds, device=device, **kwargs)
