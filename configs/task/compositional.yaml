# @package _global_
# task=compositional: Navigate to the object, then relocate it (chip.envs.tasks.compositional).
# task_cfg.<field>=… overrides a field of CompositionalConfig (its defaults); rewards/terminations: env.*
defaults:
  - /task_cfg: compositional  # the node of its typed config (chip.envs.tasks.registry)
task: compositional
