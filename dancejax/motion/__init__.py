"""dancejax.motion."""
