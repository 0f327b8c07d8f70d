# python scripts/eval.py stage=2 ...; every field of chip.stages.config.Stage2EvalConfig can be overridden
defaults:
  - eval_stage2_schema
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
