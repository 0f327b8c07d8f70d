# @package _global_
# task=relocation: Object relocation: move the object to a 3-D target and hold it there (chip.envs.tasks.relocation).
# task_cfg.<field>=… overrides a field of its typed config; rewards/terminations: env.rewards / env.terminations
task: relocation
task_cfg:
  episode_length_s: 15.0
  hold_s: 2.5
  table_column: "Object Reloc."
  report_collisions: false
  reloc_distance: [1.0, 2.0]
  reloc_start_gap: [0.3, 0.8]
  reach_margin: 0.45
  required_modalities: []  # e.g. [height]: refuse a Stage-II prior that never trained one (else masked)
