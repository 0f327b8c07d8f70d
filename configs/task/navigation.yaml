# @package _global_
# task=navigation: Scene navigation: walk to a planar target among furniture and stop there (chip.envs.tasks.navigation).
# task_cfg.<field>=… overrides a field of NavigationConfig (its defaults); rewards/terminations: env.*
defaults:
  - /task_cfg: navigation  # the node of its typed config (chip.envs.tasks.registry)
task: navigation
