# python scripts/train.py stage=1 expert=trashcan [num_envs=4096 max_iterations=... device=cuda seed=0
#   resume=PATH corpus=PATH]; every field of chip.stages.config.TrainConfig can be overridden (env.*, ppo.*).
defaults:
  - train_schema
  - expert: trashcan  # configs/expert/<name>.yaml: `expert=NAME` selects one (Hydra lists the choices)
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
