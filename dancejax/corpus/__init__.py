"""dancejax.corpus."""
