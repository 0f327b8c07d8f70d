# @package _global_
# Stage-I expert 'trashcan': tracks the clip categories ['trashcan'] (chip.motion.categories.EXPERTS).
# Per-expert overrides of TrainConfig / EvalConfig fields go here (none: the paper trains all experts alike).
expert: trashcan
