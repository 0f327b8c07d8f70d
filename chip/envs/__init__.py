"""Batched RL environments: pure term functions (rewards, observations, terminations) + env classes."""
