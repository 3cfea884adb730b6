"""Training a model: a run's checkpoints (checkpointer), its workdir (workdir), the jitted
step (step), the epoch loop (loop), the export of a model (export), a run's record and
curves (experiments).
"""
