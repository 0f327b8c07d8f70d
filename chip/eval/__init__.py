"""Rollouts and metrics (Stage-I tracking evaluation, video)."""
