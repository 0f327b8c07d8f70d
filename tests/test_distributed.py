"""Issue 14: data-parallel Stage I with torch.distributed, on CPU with gloo and 2 processes.

Ranks are ``torch.multiprocessing`` spawns that get torchrun's env vars (RANK, LOCAL_RANK, WORLD_SIZE,
MASTER_ADDR, MASTER_PORT); the CLI test launches ``torchrun`` itself. Results come back as files.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import torch.multiprocessing as mp

from chip import CONFIGS_DIR, REPO_ROOT
from chip.utils import distributed

# the spawned ranks import this module: chip's heavier modules are imported inside the functions that use them
TINY = ["stage=1", "expert=trashcan", "num_envs=2", "device=cpu", "ppo.num_steps_per_env=4", "ppo.hidden_dims=[16]"]
WORLD = 2


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    from chip.motion.synthetic import write_synthetic_corpus

    return write_synthetic_corpus(tmp_path_factory.mktemp("corpus"), ("trashcan",), 1, 1.0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, fn, world: int, port: int, args: tuple) -> None:
    os.environ.update(
        RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port)
    )
    torch.set_num_threads(1)
    with distributed.process_group("cpu"):
        fn(rank, *args)


def spawn(fn, *args, world: int = WORLD) -> None:
    """Run ``fn(rank, *args)`` in ``world`` gloo ranks (a failing rank fails the test)."""
    mp.start_processes(_rank_main, args=(fn, world, _free_port(), args), nprocs=world, start_method="spawn")


def _state(module: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


# ------------------------------------------------------------------------------------------- launch parsing
def test_dist_info_and_device_errors_name_the_variable():
    assert distributed.dist_info({}) == distributed.DistInfo(0, 0, 1)
    info = distributed.dist_info({"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "3"})
    assert (info.rank, info.local_rank, info.world_size, info.is_main) == (3, 3, 4, False)
    with pytest.raises(distributed.DistributedError, match="RANK is not set"):
        distributed.dist_info({"WORLD_SIZE": "2", "LOCAL_RANK": "0"})
    with pytest.raises(distributed.DistributedError, match=r"RANK=2 is outside \[0, WORLD_SIZE=2\)"):
        distributed.dist_info({"WORLD_SIZE": "2", "RANK": "2", "LOCAL_RANK": "0"})
    with pytest.raises(distributed.DistributedError, match="WORLD_SIZE='two' is not an integer"):
        distributed.dist_info({"WORLD_SIZE": "two"})
    assert distributed.device_for_rank("cpu", info) == "cpu" and distributed.backend_for("cpu") == "gloo"
    if torch.distributed.is_nccl_available():
        assert distributed.backend_for("cuda:1") == "nccl"
    else:  # a CPU build of torch (this CI)
        with pytest.raises(distributed.DistributedError, match="needs the torch.distributed 'nccl' backend"):
            distributed.backend_for("cuda:1")
    with pytest.raises(distributed.DistributedError, match="device=cuda:0 but this process has LOCAL_RANK=3"):
        distributed.device_for_rank("cuda:0", info)
    assert distributed.seed_for_rank(7, info) == 10
    assert not distributed.init_process_group("cpu", distributed.DistInfo())  # one process: no group


def test_minibatch_smaller_than_world_size_is_a_config_error():
    from omegaconf import OmegaConf

    from chip.stages.config import TrainConfig
    from chip.stages.stage1 import make_runner
    from chip.utils.config import ConfigError

    cfg = OmegaConf.structured(TrainConfig(num_envs=2))
    cfg.ppo.num_steps_per_env, cfg.ppo.minibatch_size = 4, 1  # 2 ranks x 8 samples: 16 mini-batches of 1
    with pytest.raises(ConfigError, match="WORLD_SIZE=2 ranks.*use ppo.minibatch_size >= 2"):
        make_runner(cfg, "cpu", None, None, distributed.DistInfo(0, 0, 2))  # raises before any env or collective


# ------------------------------------------------------------------------------------------- utils for stages
def _utils_rank(rank: int) -> dict:
    torch.manual_seed(rank)  # different weights and data per rank
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4), torch.nn.Linear(4, 1))
    net[1].running_mean += rank  # a buffer differs too
    distributed.broadcast_parameters(net)
    state = _state(net)
    x = torch.randn(8, 3) + rank
    net(x).square().sum().backward()
    local = [p.grad.clone() for p in net.parameters()]
    distributed.all_reduce_gradients(net.parameters())
    mean, std = distributed.global_mean_std(x)
    loss = distributed.all_reduce_mean({"a": float(rank), "b": 2.0 * rank})
    return {
        "state": state,
        "local": local,
        "grad": [p.grad for p in net.parameters()],
        "x": x,
        "mean": mean,
        "std": std,
        "loss": loss,
        "main": distributed.is_main_process(),
    }


def _rank(rank: int, ppo_cfg: dict, runner_cfg, out: Path) -> None:
    """Every multi-process check in one spawn (a process start costs seconds): the utils, PPO on fixed data,
    then the Stage-I runner through the sim."""
    multi_gpu = {"global_rank": rank, "local_rank": rank, "world_size": WORLD}
    ppo = _ppo_on_fixed_data(ppo_cfg, slice(rank * ENVS, (rank + 1) * ENVS), multi_gpu)
    torch.save({"utils": _utils_rank(rank), "ppo": ppo, "runner": _runner_rank(runner_cfg)}, out / f"{rank}.pt")


@pytest.fixture(scope="module")
def ranks(corpus, tmp_path_factory) -> tuple[list[dict], dict, object]:
    """What each of 2 gloo ranks returned, the PPO config and the Stage-I config they used."""
    from hydra import compose, initialize_config_dir

    from chip.stages.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        runner_cfg = compose(
            config_name="train",
            overrides=[*TINY, f"corpus={corpus}", "ppo.learning_rate=0.003", "ppo.minibatch_size=4"],
        )
    out = tmp_path_factory.mktemp("ranks")
    ppo_cfg = _ppo_config()
    spawn(_rank, ppo_cfg, runner_cfg, out)
    return [torch.load(out / f"{i}.pt") for i in range(WORLD)], ppo_cfg, runner_cfg


def test_utils_broadcast_average_gradients_and_statistics(ranks):
    r = [rank["utils"] for rank in ranks[0]]
    assert all(torch.equal(r[0]["state"][k], r[1]["state"][k]) for k in r[0]["state"])  # incl. BatchNorm buffers
    for g0, g1, l0, l1 in zip(r[0]["grad"], r[1]["grad"], r[0]["local"], r[1]["local"], strict=True):
        assert not torch.equal(l0, l1)  # the ranks had different gradients ...
        assert torch.equal(g0, g1) and torch.allclose(g0, (l0 + l1) / 2, atol=1e-6)  # ... now their mean
    x = torch.cat([r[0]["x"], r[1]["x"]])
    assert torch.allclose(r[0]["mean"], x.mean(), atol=1e-6) and torch.allclose(r[1]["std"], x.std(), atol=1e-6)
    assert r[0]["loss"] == r[1]["loss"] == {"a": 0.5, "b": 1.0}
    assert (r[0]["main"], r[1]["main"]) == (True, False)


# ------------------------------------------------------------------------------------------- (a) through the sim
def _runner_rank(cfg) -> dict:
    from chip.stages.stage1 import make_runner

    runner = make_runner(cfg, "cpu", None, None)
    runner.learn(num_learning_iterations=2)
    return {
        "actor": _state(runner.alg.actor),
        "critic": _state(runner.alg.critic),
        "lr": runner.alg.learning_rate,
        "obs": runner.env.get_observations()["proprio"].clone(),
        "multi_gpu": runner.cfg["multi_gpu"],
        "mini_batches": runner.alg.num_mini_batches,
    }


def test_after_updates_weights_normalisers_and_lr_are_bit_identical_across_ranks(ranks):
    r, cfg = [rank["runner"] for rank in ranks[0]], ranks[2]
    assert r[0]["multi_gpu"] == {"global_rank": 0, "local_rank": 0, "world_size": 2}
    assert r[0]["mini_batches"] == WORLD * 2 * 4 // 4  # sized for all ranks' envs: 2 ranks x 2 envs x 4 steps
    assert not torch.equal(r[0]["obs"], r[1]["obs"])  # seeds offset by rank: own actions and episodes
    for part in ("actor", "critic"):
        for k, v in r[0][part].items():
            assert torch.equal(v, r[1][part][k]), f"{part}.{k} differs across ranks"
    norm = r[0]["actor"]["obs_normalizer.count"]
    assert int(norm) == 2 * WORLD * cfg.num_envs * cfg.ppo.num_steps_per_env  # both ranks' samples, 2 updates
    assert r[0]["lr"] == r[1]["lr"] != cfg.ppo.learning_rate  # the adaptive rate moved, identically


# ------------------------------------------------------------------------------------------- (b) 2 ranks == 1 process
ENVS, STEPS, GROUPS = 6, 5, {"proprio": 5, "reference": 4, "object": 3, "privileged": 2}


def _rollouts(iterations: int = 2) -> list[dict]:
    """A fixed synthetic rollout per iteration for 2·ENVS envs (obs off-centre so the normaliser matters)."""
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(123)
    out = []
    for _ in range(iterations):
        obs = [
            TensorDict(
                {k: 3.0 + 2.0 * torch.randn(2 * ENVS, d, generator=g) for k, d in GROUPS.items()}, batch_size=[2 * ENVS]
            )
            for _ in range(STEPS + 1)
        ]
        out.append(
            {
                "obs": obs,
                "actions": 0.3 * torch.randn(STEPS, 2 * ENVS, 2, generator=g),
                "rewards": torch.randn(STEPS, 2 * ENVS, generator=g),
                "dones": torch.rand(STEPS, 2 * ENVS, generator=g) < 0.15,
            }
        )
    return out


def _ppo_config() -> dict:
    """The Stage-I rsl-rl config (built here: the ranks need not import the sim), for the global env count."""
    from omegaconf import OmegaConf

    from chip.algorithms.ppo import PPOConfig
    from chip.stages.stage1 import rsl_rl_config

    ppo = OmegaConf.structured(
        PPOConfig(hidden_dims=[16], num_steps_per_env=STEPS, num_learning_epochs=3, learning_rate=0.01)
    )
    return rsl_rl_config(ppo, 2 * ENVS, 1)  # 2·ENVS: all ranks' envs (make_runner: num_envs · world size)


def _ppo_on_fixed_data(cfg: dict, envs: slice, multi_gpu: dict | None) -> dict:
    """``ChipPPO`` built as the Stage-I runner builds it (``cfg``), updated on ``envs`` of ``_rollouts()``."""
    from chip.algorithms.ppo import ChipPPO

    cfg = {**cfg, "multi_gpu": multi_gpu}
    data = _rollouts()
    n = envs.stop - envs.start
    torch.manual_seed(0)  # same initial weights everywhere (the runner also broadcasts them)
    alg = ChipPPO.construct_algorithm(data[0]["obs"][0][envs], SimpleNamespace(num_envs=n, num_actions=2), cfg, "cpu")
    if multi_gpu:
        alg.broadcast_parameters()
    losses = []
    for it in data:
        with torch.inference_mode():
            for t in range(STEPS):
                obs = it["obs"][t][envs]
                alg.act(obs)  # values and distribution; the sampled actions are replaced by the fixed ones
                alg.transition.actions = it["actions"][t, envs]
                alg.transition.actions_log_prob = alg.actor.get_output_log_prob(alg.transition.actions).detach()
                alg.process_env_step(it["obs"][t + 1][envs], it["rewards"][t, envs], it["dones"][t, envs], {})
            alg.compute_returns(it["obs"][STEPS][envs])
        losses.append(alg.update())
    return {"losses": losses, "actor": _state(alg.actor), "critic": _state(alg.critic), "lr": alg.learning_rate}


def test_two_ranks_match_one_process_with_twice_the_envs(ranks):
    r = [rank["ppo"] for rank in ranks[0]]
    one = _ppo_on_fixed_data(ranks[1], slice(0, 2 * ENVS), None)
    assert r[0]["losses"] == r[1]["losses"]  # the logged loss is the mean over the ranks
    for it, (l2, l1) in enumerate(zip(r[0]["losses"], one["losses"], strict=True)):
        for k in l1:
            assert l2[k] == pytest.approx(l1[k], rel=1e-4, abs=1e-6), f"iteration {it}: {k}"
    for part in ("actor", "critic"):
        for k, v in one[part].items():
            assert torch.equal(r[0][part][k], r[1][part][k])
            assert torch.allclose(r[0][part][k].float(), v.float(), rtol=1e-4, atol=1e-5), f"{part}.{k}"
    assert r[0]["lr"] == pytest.approx(one["lr"]) and one["lr"] != 0.01  # the adaptive lr moved the same way


# ------------------------------------------------------------------------------------------- CLI under torchrun
def test_torchrun_resume_on_two_ranks_writes_from_rank_zero_only(corpus, tmp_path):
    import yaml

    run_dir = tmp_path / "run"
    args = [*TINY, f"corpus={corpus}", f"run_dir={run_dir}", "max_iterations=1", "log_git_diff=false"]
    from hydra import compose, initialize_config_dir

    from chip.stages import run
    from chip.stages.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        run(compose(config_name="train", overrides=args), "train")  # one process, in this one
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    train = str(REPO_ROOT / "scripts" / "train.py")
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={WORLD}"]
    p = subprocess.run(
        [*torchrun, train, *args, f"resume={run_dir / 'model_0.pt'}"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert p.stdout.count("Learning iteration 1/2") == 1  # rank 0 prints, rank 1 does not
    ckpt = torch.load(run_dir / "model_1.pt", weights_only=True)
    assert (ckpt["iteration"], ckpt["world_size"]) == (1, WORLD)
    history = yaml.safe_load((run_dir / "config_history.yaml").read_text())
    assert [h["start_iteration"] for h in history] == [0, 1]  # one entry per start, not per rank
    assert len(list(run_dir.glob("events.out.tfevents.*"))) == 2  # one TensorBoard writer per start
    assert sorted(p.name for p in run_dir.glob("*.pt")) == ["model_0.pt", "model_1.pt", "policy.pt"]
