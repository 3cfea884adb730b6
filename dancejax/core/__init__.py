"""dancejax.core."""
