"""dancejax.nn."""
