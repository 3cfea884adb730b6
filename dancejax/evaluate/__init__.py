"""Evaluate a model: ``python -m dancejax evaluate --checkpoint CKPT --data data``.

The sub-package's modules: :mod:`~dancejax.evaluate.metrics` (the figures on joint
positions), :mod:`~dancejax.evaluate.references` (the real motion a dance is measured
against), :mod:`~dancejax.evaluate.scores` (the figures of one dance),
:mod:`~dancejax.evaluate.pipeline` (the whole evaluation), :mod:`~dancejax.evaluate.report`
(the table and the JSON), :mod:`~dancejax.evaluate.clip` (one clip against the real one)
and ``__main__`` (the command line). This face hands on the names a caller of the
evaluation needs.

The model dances to each validation song (whole songs the training run held out, per
genre; the split is recomputed from the checkpoint's config, so it is the training run's)
or to the songs given with ``--songs``; every figure is computed per genre against the real
motion of that genre, next to baselines and to what the real clips themselves score. One
aligned table is printed and the same figures are written as JSON.

What is measured, and on what:

* **Positions.** The body's figures are computed on joint positions from forward
  kinematics with the root *pinned at the origin*, so that a model that travels
  (``predict_root``) and one that dances on the spot are measured alike, and real clips
  without their travel too; the root's rotation (turning, spinning) is kept. The floor's
  figures (travel, skating, air, reach) use the root's own path: the one the dance's BVH
  holds.
* **The dance** is what ``sample.py`` writes (:func:`dancejax.dancing.post.to_motion`: the
  low-pass filtered BVH), unless ``--raw``. Hip flips are always counted on the raw model
  output as well as on the dance (the filter smears a flip over a few frames, below the
  threshold, but it is still there).
* **Reference motion** of a genre: its training clips (every window). A real clip being
  measured never counts in its own reference: the "real clips" yardstick row measures each
  clip of the genre against the training clips of the genre without the clip's take.
* **Windows**: 4-s windows every 2 s for the classifier and the kinetic features; 1-s
  windows for freezing and novelty. FID_k of a long dance is the median over pieces as long
  as the genre's median training clip (so that it is estimated from as many windows as a
  real clip's: FID's small-sample bias then treats both alike).

See ``README.md``, "Evaluating", for the columns and the goals.
"""

from dancejax.evaluate.pipeline import DEFAULT_CHECKPOINT, LONG_FRAMES, evaluate, measured_dance
from dancejax.evaluate.references import (EvaluateError, GenreReference, References,
                                          build_references, pinned_positions)
from dancejax.evaluate.report import COLUMNS, format_table, json_ready, table_rows
from dancejax.evaluate.scores import Segment, Songs, figures, loudness, mean_pose, yardstick



# The command line is dancejax/evaluate/__main__.py (``python -m dancejax evaluate``); it is
# not imported here, so that running it as a program does not import it twice.

__all__ = ["COLUMNS", "DEFAULT_CHECKPOINT", "EvaluateError", "GenreReference", "LONG_FRAMES",
           "References", "Segment", "Songs", "build_references", "evaluate", "figures",
           "format_table", "json_ready", "loudness", "mean_pose", "measured_dance",
           "pinned_positions", "table_rows", "yardstick"]
