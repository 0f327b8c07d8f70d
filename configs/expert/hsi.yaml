# @package _global_
# Stage-I expert 'hsi': tracks the clip categories ['scene'] (chip.motion.categories.EXPERTS).
# Per-expert overrides of TrainConfig / EvalConfig fields go here (none: the paper trains all experts alike).
expert: hsi
