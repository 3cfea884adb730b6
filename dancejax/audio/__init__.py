"""dancejax.audio."""
