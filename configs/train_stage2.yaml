# python scripts/train.py stage=2 ...; every field of chip.stages.config.Stage2Config can be overridden
defaults:
  - train_stage2_schema
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
