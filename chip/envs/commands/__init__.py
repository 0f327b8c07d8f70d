"""Commands: what the policy is asked to do (``MotionCommand``: a reference motion; task goals later).

A command is a plain object with this interface, called by the env core (``chip.envs.core.Env``):
    world_config(cfg, device) -> WorldConfig     objects and furniture slots the worlds need
    bind(env)                                    after the sim exists: tables and buffers on env.device
    resample(env_ids, **args) -> dict            new episodes: the state ``sim.reset`` gets (robot, objects)
    advance(dt)                                  after each sim step
    next_target() -> target                      what the next action should reach (inside a CUDA graph)
    compute_metrics(target)                      errors of the current state vs ``target`` (``self.metrics``)
    metrics_log() -> {name: scalar tensor}       logged every step
    finished() -> (N,) bool                      the command ran out (a bootstrapped time-out)
"""

from chip.envs.commands.motion import MotionCommand

__all__ = ["MotionCommand"]
