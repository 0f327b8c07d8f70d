# @package _global_
# task=compositional: Navigate to the object, then relocate it (chip.envs.tasks.compositional).
# task_cfg.<field>=… overrides a field of its typed config; rewards/terminations: env.rewards / env.terminations
task: compositional
task_cfg:
  episode_length_s: 25.0
  hold_s: 2.5
  table_column: "Compositional"
  report_collisions: true
  reloc_distance: [1.0, 2.0]
  comp_distance: [1.5, 3.0]
  reach_margin: 0.45
  required_modalities: []  # e.g. [height]: refuse a Stage-II prior that never trained one (else masked)
