"""dancejax.dance."""
