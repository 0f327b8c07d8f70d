# @package _global_
# Stage-I expert 'woodchair': tracks the clip categories ['woodchair'] (chip.motion.categories.EXPERTS).
# Per-expert overrides of TrainConfig / EvalConfig fields go here (none: the paper trains all experts alike).
expert: woodchair
