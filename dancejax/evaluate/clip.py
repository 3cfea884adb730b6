"""One clip's prediction against its ground truth: ``python -m dancejax evaluate --plot-clip
CLIP`` (the thesis's figures of angular velocity, acceleration and jerk, predicted and real).

The model starts from the clip's first real pose and dances to the music the corpus pairs
with the clip (:func:`dancejax.dancing.generate.predict_clip`); the dance is measured as
everywhere in the evaluation (the filtered BVH unless ``raw``), and the real clip as it is.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from dancejax.core import io
from dancejax.formats import viz
from dancejax.nn import checkpoint, precision as precision_lib
from dancejax.corpus import dataset as dataset_lib
from dancejax.dancing import generate, post, settings
from dancejax.evaluate.pipeline import check_match, measured
from dancejax.evaluate.references import EvaluateError

__all__ = ["find_clip", "plot_clip"]


def find_clip(dataset: dataset_lib.Dataset, clip: str) -> tuple[dataset_lib.Example, str]:
    """``(example, "validation" | "training")`` of the clip named ``clip`` (its file name
    without ``.bvh``/``.bvh.gz``). Raises EvaluateError naming the clips there are."""
    name = clip.removesuffix(".gz").removesuffix(".bvh")
    for split, examples in (("validation", dataset.val), ("training", dataset.train)):
        for ex in examples:
            if ex.clip == name:
                return ex, split
    val = ", ".join(ex.clip for ex in dataset.val)
    raise EvaluateError(f"--plot-clip {clip}: no such clip in the corpus (validation clips: "
                        f"{val})")


def plot_clip(checkpoint_path: str | os.PathLike | None, data_root: str | os.PathLike, clip: str,
              out: str | os.PathLike, *, raw: bool = False,
              cache_dir: str | os.PathLike | None = None, precision: str = "f32",
              max_frames: int | None = None, overwrite: bool = False,
              filter_order: int = post.DEFAULT_FILTER_ORDER,
              cutoff: float = post.DEFAULT_CUTOFF_HZ,
              log: Callable[[str], None] = lambda s: None) -> Path:
    """Write the PNG of ``clip``'s prediction against the real clip
    (:func:`dancejax.formats.viz.plot_prediction`: left forearm and abdomen, every 5th frame);
    returns its path. ``checkpoint_path`` None: the bundled model. ``max_frames`` cuts the
    clip (default: whole)."""
    try:
        precision, _ = precision_lib.resolve(precision)
    except ValueError as e:
        raise EvaluateError(str(e)) from None
    loaded = checkpoint.Bundle.load(checkpoint_path)
    cache = Path(cache_dir) if cache_dir else io.default_cache_dir()
    log(f"loading the corpus {data_root} (split of seed {loaded.config.seed})")
    dataset = dataset_lib.load_dataset(data_root, loaded.config, cache_dir=cache, progress=False)
    check_match(loaded, dataset, str(loaded.path))
    example, split = find_clip(dataset, clip)
    graphdef = precision_lib.graphdef_for(loaded.graphdef, loaded.params, precision)
    dance = generate.predict_clip(graphdef, loaded.params, loaded.stats, example, max_frames)
    try:
        _, predicted = measured(loaded, dance.poses, raw, dance.root, filter_order, cutoff)
    except settings.SampleError as e:
        raise EvaluateError(str(e)) from None
    epoch = loaded.info.get("epoch")
    title = (f"{example.clip} ({split} clip, {example.genre}, music {example.song}): "
             f"predicted{' (raw)' if raw else ''} against real"
             + (f", epoch {epoch}" if epoch is not None else ""))
    try:
        return viz.plot_prediction(example.quats[:len(predicted)], predicted,
                                   loaded.skeleton.names, float(loaded.config.fps), out,
                                   title=title, overwrite=overwrite)
    except ValueError as e:
        raise EvaluateError(f"--plot-clip {clip}: {e}") from None
