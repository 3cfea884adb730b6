"""dancejax.apps."""
