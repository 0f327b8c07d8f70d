# python scripts/eval.py stage=3 ...; every field of chip.stages.stage3_config.Stage3EvalConfig can be overridden
defaults:
  - eval_stage3_schema
  - task: compositional
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
