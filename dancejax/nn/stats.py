"""What a model runs with besides its parameters: the statistics of its training split
(:class:`Stats`, saved with every checkpoint) and the normalisations they define.

* The music: raw STFT magnitudes (or compact features) -> z-scores of ``log1p``, per
  feature (:func:`normalize_audio`). One formula for both array libraries: the training
  batches normalise in NumPy, generation inside the compiled chunk (``xp=jax.numpy``: one
  fused pass on every core instead of three single-threaded NumPy ones).
* The root of a model that travels: heading-frame velocities and height -> z-scale
  (:func:`normalize_root`, :func:`denormalize_root`, :func:`root_scale`).

:func:`dancejax.corpus.dataset.compute_stats` computes a :class:`Stats` from a corpus's
training clips.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Stats", "denormalize_root", "normalize_audio", "normalize_root", "root_scale"]


@dataclasses.dataclass(frozen=True)
class Stats:
    """The statistics of a training split.

    audio_mean, audio_std: (A,) of log1p(features); root_mean, root_std: (3,);
    seed_poses: (G, J, 4) a real starting pose per genre (first frame of its first training
    clip) used to start generation.
    """

    audio_mean: np.ndarray
    audio_std: np.ndarray
    root_mean: np.ndarray
    root_std: np.ndarray
    seed_poses: np.ndarray


def normalize_audio(features, mean, std, *, xp=np):
    """``(..., A)`` raw magnitudes -> ``(..., A)`` float32 z-scores of ``log1p(magnitude)``
    with ``mean, std (A,)`` (:attr:`Stats.audio_mean`, :attr:`Stats.audio_std`); ``xp`` is
    ``numpy`` or ``jax.numpy`` (traced, inside a compiled program)."""
    return (xp.log1p(xp.asarray(features, xp.float32)) - mean) / std


def root_scale(stats: Stats) -> np.ndarray:
    """``(3,)``: what :func:`normalize_root` divides the root features by: the horizontal
    spread of the training clips' root positions for both velocities (units/s come out
    near 1), the height's own spread for the height."""
    horizontal = float(np.hypot(stats.root_std[0], stats.root_std[2]))
    return np.asarray([horizontal, horizontal, stats.root_std[1]], np.float32)


def normalize_root(root_feat: np.ndarray, stats: Stats) -> np.ndarray:
    """``(..., 3)`` root features (:func:`dancejax.motion.ground.root_features`) -> z-scale,
    float32: the velocities divided by :func:`root_scale`, the height centred on the mean
    root height."""
    centre = np.asarray([0.0, 0.0, stats.root_mean[1]], np.float32)
    return ((np.asarray(root_feat, np.float32) - centre) / root_scale(stats)).astype(np.float32)


def denormalize_root(z: np.ndarray, stats: Stats) -> np.ndarray:
    """Inverse of :func:`normalize_root`."""
    centre = np.asarray([0.0, 0.0, stats.root_mean[1]], np.float32)
    return np.asarray(z, np.float32) * root_scale(stats) + centre
