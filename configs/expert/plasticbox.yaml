# @package _global_
# Stage-I expert 'plasticbox': tracks the clip categories ['plasticbox'] (chip.motion.categories.EXPERTS).
# Per-expert overrides of TrainConfig / EvalConfig fields go here (none: the paper trains all experts alike).
expert: plasticbox
