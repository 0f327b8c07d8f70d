# python scripts/train.py stage=baseline method=tokenhsi|maskedmimic task=navigation ...; every field of
# chip.baselines.config.BaselineConfig can be overridden (tokenhsi.*, maskedmimic.*, env.*, tracking_env.*).
# A baseline checkpoint is evaluated by Stage III's command: python scripts/eval.py task=TASK checkpoint=PATH
defaults:
  - train_baseline_schema
  - task: navigation
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
