"""Networks: the Stage-I MLP actor (tanh output) on top of rsl-rl's models; the Stage-II VQ-VAE student
(``student``, ``vq``) and the context-conditioned transformer prior (``prior``)."""
