# python scripts/train.py stage=3 ...; every field of chip.stages.stage3_config.Stage3Config can be overridden
defaults:
  - train_stage3_schema
  - task: navigation
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
