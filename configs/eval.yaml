# python scripts/eval.py stage=1 expert=trashcan checkpoint=PATH [num_episodes=... video=true device=cpu]
defaults:
  - eval_schema
  - expert: trashcan  # configs/expert/<name>.yaml: `expert=NAME` selects one (Hydra lists the choices)
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
