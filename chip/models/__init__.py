"""Networks: the Stage-I MLP actor (tanh output) on top of rsl-rl's models."""
