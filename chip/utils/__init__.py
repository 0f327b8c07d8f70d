"""Small shared helpers: rotations, checkpoint IO, configs, logging."""
