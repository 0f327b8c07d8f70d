# @package _global_
# Stage-I expert 'largetable': tracks the clip categories ['largetable'] (chip.motion.categories.EXPERTS).
# Per-expert overrides of TrainConfig / EvalConfig fields go here (none: the paper trains all experts alike).
expert: largetable
