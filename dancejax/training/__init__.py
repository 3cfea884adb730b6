"""dancejax.training."""
