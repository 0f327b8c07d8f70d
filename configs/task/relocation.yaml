# @package _global_
# task=relocation: Object relocation: move the object to a 3-D target and hold it there (chip.envs.tasks.relocation).
# task_cfg.<field>=… overrides a field of RelocationConfig (its defaults); rewards/terminations: env.*
defaults:
  - /task_cfg: relocation  # the node of its typed config (chip.envs.tasks.registry)
task: relocation
