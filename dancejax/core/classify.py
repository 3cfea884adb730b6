"""A small classifier for the genre of motion (dancejax.evaluate.metrics) and of music
(dancejax.audio.recognizer): multinomial logistic regression on z-scored features, full-batch
gradient descent in NumPy, deterministic. Its parameters are plain arrays, so it is saved
as JSON (:meth:`Classifier.to_dict`), never pickled.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["Classifier", "fit_classifier", "predict", "predict_proba", "zscore_stats"]


def zscore_stats(real_feats) -> tuple[np.ndarray, np.ndarray]:
    """``(mean (D,), std (D,))`` of real feature rows ``(N, D)``; std floored at 1e-8.

    Bailando's ``normalize``: both sets are z-scored by the real (ground-truth) rows.
    """
    x = np.asarray(real_feats, np.float64)
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"real_feats: expected (N >= 1, D), got {x.shape}")
    return x.mean(axis=0), np.maximum(x.std(axis=0), 1e-8)


@dataclasses.dataclass(frozen=True)
class Classifier:
    """Multinomial logistic regression on z-scored features.

    mean, std: (D,) the training rows' statistics; weights (D, C); bias (C,).
    """

    mean: np.ndarray
    std: np.ndarray
    weights: np.ndarray
    bias: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (nested lists of float64, which round-trip exactly through JSON)."""
        return {f.name: np.asarray(getattr(self, f.name), np.float64).tolist()
                for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, raw: Any) -> "Classifier":
        """Inverse of :meth:`to_dict`; ValueError on missing keys, bad shapes or values."""
        names = [f.name for f in dataclasses.fields(cls)]
        if not isinstance(raw, dict) or sorted(raw) != sorted(names):
            raise ValueError(f"a classifier needs exactly the keys {', '.join(names)}")
        try:
            arrays = {k: np.asarray(raw[k], np.float64) for k in names}
        except (TypeError, ValueError):
            raise ValueError("a classifier's values must be numeric arrays") from None
        d = arrays["mean"].shape
        if (len(d) != 1 or arrays["std"].shape != d or arrays["weights"].ndim != 2
                or arrays["weights"].shape[0] != d[0]
                or arrays["bias"].shape != arrays["weights"].shape[1:]):
            raise ValueError(f"a classifier's shapes disagree: "
                             f"{ {k: v.shape for k, v in arrays.items()} }")
        if not all(np.all(np.isfinite(v)) for v in arrays.values()) or np.any(
                arrays["std"] <= 0):
            raise ValueError("a classifier's values must be finite (std positive)")
        return cls(**arrays)


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def fit_classifier(feats, labels, num_classes: int, *, l2: float = 1e-2, steps: int = 500,
                   lr: float = 0.5) -> Classifier:
    """Fit multinomial logistic regression by full-batch gradient descent.

    Args:
      feats: ``(N, D)`` feature rows (e.g. :func:`classifier_features` of real windows).
      labels: ``(N,)`` ints in ``[0, num_classes)``.
      l2: weight decay on the weights (not the bias). Classes are weighted by the inverse
        of their frequency, so a genre with few windows is not simply outvoted.

    The loss is convex and the features z-scored, so a fixed step size converges; the
    result is deterministic (zero initialisation, no randomness).
    """
    x = np.asarray(feats, np.float64)
    y = np.asarray(labels, np.int64)
    if x.ndim != 2 or y.shape != (x.shape[0],) or x.shape[0] == 0:
        raise ValueError(f"fit_classifier: expected (N >= 1, D) and (N,), got {x.shape}, "
                         f"{y.shape}")
    if y.min() < 0 or y.max() >= num_classes:
        raise ValueError(f"labels must lie in [0, {num_classes}), got {y.min()}..{y.max()}")
    mean, std = zscore_stats(x)
    x = (x - mean) / std
    onehot = np.eye(num_classes)[y]
    counts = np.maximum(onehot.sum(0), 1.0)
    sample_w = (x.shape[0] / (num_classes * counts))[y]
    sample_w = sample_w / sample_w.sum()
    w = np.zeros((x.shape[1], num_classes))
    b = np.zeros(num_classes)
    for _ in range(steps):
        grad_z = (_softmax(x @ w + b) - onehot) * sample_w[:, None]
        w -= lr * (x.T @ grad_z + l2 * w)
        b -= lr * grad_z.sum(0)
    return Classifier(mean=mean, std=std, weights=w, bias=b)


def predict_proba(clf: Classifier, feats) -> np.ndarray:
    """``(N, D)`` -> ``(N, C)`` class probabilities."""
    x = (np.asarray(feats, np.float64) - clf.mean) / clf.std
    return _softmax(x @ clf.weights + clf.bias)


def predict(clf: Classifier, feats) -> np.ndarray:
    """``(N, D)`` -> ``(N,)`` int64 most likely class."""
    return np.argmax(predict_proba(clf, feats), axis=1)


