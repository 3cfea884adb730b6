"""dancejax.formats."""
