# @package _global_
# Stage-I expert 'locomotion': tracks the clip categories ['locomotion', 'box_transport'] (chip.motion.categories.EXPERTS).
# Per-expert overrides of TrainConfig / EvalConfig fields go here (none: the paper trains all experts alike).
expert: locomotion
