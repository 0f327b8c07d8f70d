# @package _global_
# task=navigation: Scene navigation: walk to a planar target among furniture and stop there (chip.envs.tasks.navigation).
# task_cfg.<field>=… overrides a field of its typed config; rewards/terminations: env.rewards / env.terminations
task: navigation
task_cfg:
  episode_length_s: 10.0
  hold_s: 2.5
  table_column: "Scene Nav."
  report_collisions: true
  nav_distance: [1.5, 3.0]
  required_modalities: []  # e.g. [height]: refuse a Stage-II prior that never trained one (else masked)
