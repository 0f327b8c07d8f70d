"""The env core: N G1 worlds, PD actions, resets, done/time-out bookkeeping, CUDA graphs and logging.

What the policy is asked to do comes from a *command* (``chip.envs.commands``): the reference motion for
tracking (``MotionCommand``), a task goal later. Rewards, terminations and observations are terms: the config
entries ``cfg.rewards``, ``cfg.terminations``, ``cfg.observations`` hold their functions (``chip.envs.terms``).
A task env is ``Env(cfg, command)``; nothing subclasses another env's internals.

Step contract (``Env.step(actions)``, one control step):
  1. non-finite actions are zeroed and their worlds flagged (``bad_actions``); actions are clamped to
     ±``ACTION_CLIP`` and written as PD targets (``chip.envs.actions``); ``sim.step()`` runs the physics;
  2. ``command.advance(dt)``; episode lengths +1;
  3. graph 1 (``_post_step``): ``command.compute_metrics(target)`` against the target the action was meant to
     reach, reward terms (Δt Σ w·term, zero in failed worlds), termination terms, time-outs
     (``command.finished()`` or the episode cap, not where terminated), the stacked log values;
  4. finished worlds are reset: ``command.resample(env_ids)`` gives the state the core writes into the sim
     (the one host sync per step is the list of those worlds);
  5. graph 2 (``_next_step``): ``command.next_target()`` (what the next action should reach) and the
     observation groups (NaN-free, clamped to ±``OBS_CLIP``).
Everything ``step`` returns belongs to the caller: graph outputs are static buffers overwritten by the next
replay, so observations, rewards, dones and logs are handed out as clones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import TensorDict

from chip.envs import actions as A
from chip.envs.term_config import TermConfig
from chip.envs.terms import (
    bind_observations,
    bind_rewards,
    bind_terminations,
    obs_schema,
    weighted_sum,
)
from chip.robot import g1
from chip.utils.cuda_graph import GraphedFn

OBS_CLIP = 100.0  # observations are clamped to ±OBS_CLIP (guards the normaliser against outliers)
# actions are clamped to ±ACTION_CLIP: twice the tanh mean's range, so only exploration noise is ever cut
ACTION_CLIP = 2.0


@dataclass
class EnvConfig:
    """Core settings shared by every env; defaults follow the paper (200 Hz physics, 50 Hz control)."""

    action_scale: float = 1.0  # PD offset per unit action in units of τ_max/k_p (chip.envs.actions; mjlab: 0.25)
    decimation: int = 4  # physics steps per control step (Δt = 4 × 0.005 s)
    episode_length_s: float = 20.0  # episode cap [s]; reaching it (or the command's end) is a bootstrapped time-out
    self_collision: bool = False  # robot-robot contacts
    cuda_graph: bool = True  # on CUDA, replay the per-step reward/observation tensor work as CUDA graphs
    failure_log_interval: int = 24  # control steps between reads of sim.failure_counts (each read syncs)
    heightmap_objects: bool = False  # objects in sim.heightmap(); False = closed form from the furniture (exact, fast)
    sim_backend: str = "auto"  # auto | warp | mujoco; auto = C MuJoCo on cpu, MuJoCo-Warp on cuda (chip.sim.backends)
    rewards: dict[str, TermConfig] = field(default_factory=dict)
    terminations: dict[str, TermConfig] = field(default_factory=dict)
    observations: dict[str, dict[str, TermConfig]] = field(default_factory=dict)


def time_outs(finished: torch.Tensor, episode_length: torch.Tensor, max_episode_length: int) -> torch.Tensor:
    """Command finished or the episode reached its step cap (N,) bool (bootstrapped, not a failure)."""
    return finished | (episode_length >= max_episode_length)


class Env:
    """Batched G1 env = core + ``command`` + configured terms; observation groups ``cfg.observations``."""

    def __init__(self, cfg: EnvConfig, command, num_envs: int, device: str = "cpu", seed: int = 0):
        from chip.sim import build_world, make_simulator

        if not cfg.action_scale > 0:
            raise ValueError(
                f"env.action_scale must be > 0 (PD offset per unit action in τ_max/k_p), got {cfg.action_scale}"
            )
        self.cfg = cfg
        self.command = command
        self.num_envs = num_envs
        self.device = device
        self.num_actions = g1.NUM_JOINTS
        self.generator = torch.Generator(device=device).manual_seed(seed)

        world = build_world(command.world_config(cfg, device))
        self.sim = make_simulator(
            world,
            num_worlds=num_envs,
            device=device,
            backend=cfg.sim_backend,
            decimation=cfg.decimation,
            heightmap_objects=cfg.heightmap_objects,
        )
        self.dt = float(self.sim.dt)
        self.max_episode_length = int(round(cfg.episode_length_s / self.dt))

        f32 = dict(dtype=torch.float32, device=device)
        self.default_joint_pos = torch.as_tensor(g1.DEFAULT_JOINT_POS, **f32)
        self.action_scale = cfg.action_scale * torch.as_tensor(g1.EFFORT_RANGE, **f32)  # (J,)
        jnt = [world.model.joint(n).id for n in g1.JOINT_NAMES]
        self.joint_low = torch.as_tensor(world.model.jnt_range[jnt, 0], **f32)
        self.joint_high = torch.as_tensor(world.model.jnt_range[jnt, 1], **f32)
        allowed = set(g1.ALLOWED_CONTACT_BODIES)
        self.undesired_contact_bodies = torch.tensor([b not in allowed for b in g1.BODY_NAMES], device=device)  # (L,)

        n = num_envs
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=device)
        self.actions = torch.zeros(n, self.num_actions, **f32)
        self.last_actions = torch.zeros(n, self.num_actions, **f32)
        self.bad_actions = torch.zeros(n, dtype=torch.bool, device=device)
        self.failed = torch.zeros(n, dtype=torch.bool, device=device)  # sim.bad_worlds | bad_actions of this step
        self._bad_action_count = torch.zeros((), dtype=torch.long, device=device)
        self._steps = 0
        self._failure_log: dict[str, float] = {}
        self.extras: dict = {"log": {}}
        self._log_names: list[str] = []
        self._heightmap: torch.Tensor | None = None  # sim.heightmap() of the refresh in progress (``heightmap``)
        self._in_refresh = False
        self._reads_heightmap = False  # set by the first refresh whose terms read the heightmap

        command.bind(self)
        self.reward_terms = bind_rewards(cfg.rewards)
        self.termination_terms = bind_terminations(cfg.terminations)
        self.obs_groups = bind_observations(cfg.observations)  # widths: from the first refresh below
        self.weights = {t.name: t.weight for t in self.reward_terms}
        # the per-step tensor work (reward/termination, next target + observations) as two CUDA graphs
        self._graph_post = GraphedFn(self._post_step, device, enabled=cfg.cuda_graph)
        self._graph_next = GraphedFn(self._next_step, device, enabled=cfg.cuda_graph)
        self.reset_envs(torch.arange(n, device=device))
        self._refresh()

    # ------------------------------------------------------------------ schema
    @property
    def obs_schema(self) -> dict[str, dict]:
        """``{group: {"terms": [names], "size": int}}``, known without stepping (saved in checkpoints)."""
        return obs_schema(self.obs_groups)

    # ------------------------------------------------------------------ actions
    def targets_from_actions(self, u: torch.Tensor) -> torch.Tensor:
        """PD targets (N, J) of actions ``u`` (N, J)."""
        return A.pd_targets(u, self.default_joint_pos, self.action_scale)

    def actions_for_targets(self, q: torch.Tensor) -> torch.Tensor:
        """The actions (N, J) whose PD targets are ``q`` (N, J)."""
        return A.actions_for_targets(q, self.default_joint_pos, self.action_scale)

    # ------------------------------------------------------------------ reset
    def reset_envs(self, env_ids: torch.Tensor, **command_args) -> None:
        """Reset ``env_ids`` to the state ``command.resample(env_ids, **command_args)`` gives."""
        if env_ids.numel() == 0:
            return
        self.episode_length_buf[env_ids] = 0
        self.actions[env_ids] = 0.0
        self.last_actions[env_ids] = 0.0
        state = self.command.resample(env_ids, **command_args)
        self.sim.reset(env_ids, **state)

    def reset_and_observe(self, env_ids: torch.Tensor, **command_args) -> TensorDict:
        """``reset_envs(env_ids, **command_args)``, then the new observations of every env (evaluation)."""
        self.reset_envs(env_ids, **command_args)
        self._refresh()
        return self._obs

    def _refresh(self) -> None:
        if self._reads_heightmap:  # cast before the graph: a warp launch is never recorded in a torch CUDA graph
            self._heightmap = self.sim.heightmap()  # (the graph reads the sim's fixed ``heights`` buffer)
        self.target, groups = self._graph_next()
        # the graph's outputs are overwritten by its next replay: the caller gets its own copies (rsl-rl keeps
        # the observation of act() and stores it only after the next env.step())
        self._obs = TensorDict(
            {k: v.clone() for k, v in groups.items()}, batch_size=[self.num_envs], device=self.device
        )

    # ------------------------------------------------------------------ step
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """One control step (module docstring). Everything returned belongs to the caller.

        A world given a non-finite action holds its default pose this step, then ends its episode as a
        failed world (counted in ``Sim/failures_nonfinite_action``).
        """
        actions = actions.detach()
        self.bad_actions.copy_(~torch.isfinite(actions).all(-1))
        self.actions.copy_(torch.nan_to_num(actions, nan=0.0, posinf=0.0, neginf=0.0).clamp(-ACTION_CLIP, ACTION_CLIP))
        self.actions.masked_fill_(self.bad_actions[:, None], 0.0)
        self._bad_action_count += self.bad_actions.sum()
        self.sim.ctrl.copy_(self.targets_from_actions(self.actions))
        self.sim.step()
        self.command.advance(self.dt)
        self.episode_length_buf += 1
        self._steps += 1

        out = self._graph_post()
        self.last_reasons, self.last_terminated, self.last_time_outs = (
            out["reasons"],
            out["terminated"],
            out["truncated"],
        )
        self.last_errors = out["err"]  # per-env metrics of this step (before any reset), for evaluation
        log_values = out["log"].clone()  # the logger keeps the step's values: detach them from the graph
        log = dict(zip(self._log_names, log_values.unbind(0)))
        if self._steps % max(self.cfg.failure_log_interval, 1) == 0:  # reading the counts syncs the device
            self._failure_log = {f"Sim/failures_{k}": float(v) for k, v in self.sim.failure_counts.items()}
            self._failure_log.update({f"Sim/limit_{k}": float(v) for k, v in self.sim.solver_limit_counts.items()})
            self._failure_log["Sim/failures_nonfinite_action"] = float(self._bad_action_count)
        log.update(self._failure_log)
        reward, dones, truncated = out["reward"].clone(), out["dones"].clone(), out["truncated"].clone()
        self.extras = {"time_outs": truncated, "log": log}
        self.last_actions.copy_(self.actions)

        env_ids = dones.nonzero().squeeze(-1)  # the one host sync per step
        if env_ids.numel():
            self.reset_envs(env_ids)
        self._refresh()
        return self._obs, reward, dones, self.extras

    def _reward_and_terminations(self, target):
        """Reward (N,), weighted contributions {term: (N,)}, metrics, reasons {term: (N,) bool} against ``target``."""
        self.failed = self.sim.bad_worlds | self.bad_actions
        self.command.compute_metrics(target)
        reward, contrib = weighted_sum(
            self.reward_terms,
            [t(self) for t in self.reward_terms],
            self.dt,
            torch.zeros(self.num_envs, device=self.device),
        )
        # a failed world's kinematics are from the failed substep (NaN/garbage): no reward, finite logs
        reward = torch.where(self.failed, 0.0, torch.nan_to_num(reward))
        contrib = {k: torch.where(self.failed, 0.0, torch.nan_to_num(v)) for k, v in contrib.items()}
        reasons = {t.name: t(self).bool() for t in self.termination_terms}
        return reward, contrib, self.command.metrics, reasons

    def _post_step(self) -> dict:
        """Reward, terminations, time-outs and the stacked log values of the step just simulated."""
        reward, contrib, err, reasons = self._reward_and_terminations(self.target)
        terminated = torch.stack(list(reasons.values())).any(0)
        truncated = time_outs(self.command.finished(), self.episode_length_buf, self.max_episode_length) & ~terminated
        log = {f"Reward/{k}": v.mean() for k, v in contrib.items()}
        log.update(self.command.metrics_log())
        log.update({f"Termination/{k}": v.float().mean() for k, v in reasons.items()})
        log["Termination/any"] = terminated.float().mean()
        log["Termination/time_out"] = truncated.float().mean()
        self._log_names = list(log)
        return {
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
            "dones": terminated | truncated,
            "reasons": reasons,
            "err": err,
            "log": torch.stack(list(log.values())),
        }

    def _next_step(self):
        """Target at t + Δt for every env (what the next action should reach) and the observations."""
        self._in_refresh = True
        try:
            target = self.command.next_target()
            groups = {name: g(self) for name, g in self.obs_groups.items()}
        finally:
            self._in_refresh, self._heightmap = False, None  # a read outside a refresh casts afresh
        return target, {k: torch.nan_to_num(v).clamp(-OBS_CLIP, OBS_CLIP) for k, v in groups.items()}

    def heightmap(self) -> torch.Tensor:
        """(N, S, S) ``sim.heightmap()``, cast once per observation refresh however many terms read it (the
        critic's ``task_height`` and the prior's context share one cast) and, once a refresh has read it, before
        the refresh's CUDA graph (``_refresh``); outside a refresh, cast on each call."""
        if self._heightmap is None:
            # while a torch CUDA graph records the refresh, a warp launch would run now and never on replay:
            # read the buffer the warm-up just cast; ``_refresh`` casts it before every replay
            capturing = self.sim.heights.is_cuda and torch.cuda.is_current_stream_capturing()
            heights = self.sim.heights if capturing else self.sim.heightmap()
            if self._in_refresh:
                self._heightmap, self._reads_heightmap = heights, True
            return heights
        return self._heightmap
