"""Small shared helpers: rotations, checkpoint IO, configs, CUDA graphs, a synthetic test corpus."""
