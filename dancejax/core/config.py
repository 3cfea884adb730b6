"""One configuration object for the whole of dancejax.

A :class:`Config` is a frozen dataclass of plain JSON types. It is built from a named
preset (``tiny``, ``default``, ``thesis``) plus overrides and passed down to every part
(corpus, model, losses, training, sampling). A run saves it as ``config.json`` in its
workdir, and every checkpoint keeps it in its ``meta/meta.json``
(:meth:`dancejax.nn.checkpoint.Bundle.meta`), so that a checkpoint alone rebuilds its
model.

Loading validates: unknown keys, missing keys and wrong types raise :class:`ConfigError`.
No pickle, no eval.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import types
import typing
from typing import Any

from dancejax.core.errors import DancejaxError

LOSSES = ("mse", "laban", "mse+laban", "mse+laban-every-4", "nll", "nll+laban")
HEADS = ("pose", "mixture")  # dancejax.nn.cell: one pose per frame, or a sampled mixture
GENRE_CONDITIONING = ("input", "every_layer", "film")
LR_SCHEDULES = ("constant", "cosine")
BACKWARDS = ("autodiff", "custom")
AUDIO_FEATURES = ("stft", "compact")  # dancejax.audio.music_features


class ConfigError(DancejaxError, ValueError):
    """A configuration that cannot be used: unknown or missing keys, wrong types or values."""


@dataclasses.dataclass(frozen=True)
class Config:
    """Every setting of a dancejax run. Sizes are per frame unless said otherwise."""

    preset: str = "default"

    # --- data -------------------------------------------------------------------------
    fps: float = 30.0  # motion frames per second inside the model (BVH at 120 is down-sampled)
    # What the model hears per motion frame (dancejax.audio.music_features): "stft", the thesis's
    # 1025 x 6 STFT magnitudes, or "compact", 80 values (mel envelope, onset, chroma, beat
    # phase, tempo) from the same STFT frames.
    audio_features: str = "stft"
    audio_dim: int = 6150  # values per frame of audio_features; set from the corpus
    num_joints: int = 43  # set from the corpus skeleton by training; never trusted as a literal
    num_genres: int = 2  # set from the corpus by training
    val_songs_per_genre: int = 1  # whole songs held out per genre
    val_clips_per_genre: int = 1  # whole takes held out per genre
    genres: tuple[str, ...] = ()  # train on these corpus genres only (empty: every genre)

    # --- model ------------------------------------------------------------------------
    encoder_sizes: tuple[int, ...] = (512, 256, 172)  # audio MLP, applied to all frames at once
    lstm_a_size: int = 256  # LSTM stack A: input = audio embedding ++ previous pose
    lstm_a_layers: int = 2
    lstm_b_size: int = 256  # LSTM stack B
    lstm_b_layers: int = 2
    dropout: float = 0.25  # on the output of stack A, training only
    genre_embedding: int = 0  # size of an explicit genre embedding; 0 = none
    # Where the genre embedding enters: "input" (stack A's input only), "every_layer" (the
    # input of every LSTM layer of both stacks and of the head), "film" (a learned scale and
    # shift of every LSTM layer's output, per genre).
    genre_conditioning: str = "input"
    # What the last layer gives per frame: "pose", one pose (the thesis), or "mixture", a
    # mixture of mixture_components diagonal Gaussians over the next frame
    # (dancejax.nn.mixture), trained by its likelihood (loss "nll" or "nll+laban") and sampled.
    head: str = "pose"
    mixture_components: int = 8
    # A mixture's pose centres relative to the pose fed in (loc = fed + output): the model
    # learns how the pose changes, not the pose itself.
    mixture_residual: bool = True
    # Probability per training step and window that the network does not see the pose fed
    # in (zeros instead; a residual mixture stays centred on it), so that its state, the
    # genre and the music must carry the next frame (MoGlow's dropout of the pose history).
    pose_dropout: float = 0.0

    # --- feeding back the previous pose -------------------------------------------------
    teacher_forcing: float = 0.3  # probability per step of feeding the ground-truth pose
    condition_length: int = 0  # >0: acLSTM schedule of N ground-truth / N own-output frames

    # --- loss -------------------------------------------------------------------------
    loss: str = "mse+laban-every-4"  # one of LOSSES ("nll..." for a mixture head)
    laban_weight: float = 1.0
    fk_weight: float = 0.0  # weight of the optional forward-kinematics position loss

    # --- sampling of training windows ------------------------------------------------
    genre_balance: bool = False  # draw each genre equally often (else clips by length)
    augment_turn: bool = False  # turn each window about the vertical axis by a random angle
    audio_dropout: float = 0.0  # probability per training window of hiding its music (zeros)
    # Probability per training window of music of another genre than its motion (the genre
    # input stays the motion's): no pairing is a real performance, so any is as true.
    cross_genre: float = 0.0
    # Probability per training window of the learned "unknown genre" input (one more
    # embedding row) instead of its genre; such a window keeps music of its own genre.
    genre_dropout: float = 0.0

    # --- travel and feet ----------------------------------------------------------------
    # Also predict the root's horizontal velocity in its own heading frame, its height and
    # which feet are planted (3 + 2 outputs per frame, the root fed back like the pose), so
    # that the dancer travels the floor and planted feet can be held (dancejax.motion.ground).
    predict_root: bool = False
    # Pair each training window with a training song played so that its beats fall on the
    # window's kinematic beats (dancejax.motion.beats.align), instead of each clip's fixed song:
    # then the music tells the model *when* to move.
    beat_pairing: bool = False
    root_weight: float = 1.0  # weight of the root features' squared error
    contact_weight: float = 0.5  # weight of the foot contacts' cross-entropy

    # --- the music-genre recognizer (saved with the model) -----------------------------
    recognizer_augment: int = 3  # augmented copies of each training song (pitch, tempo, ...)

    # --- optimisation -----------------------------------------------------------------
    lr: float = 1e-3
    lr_schedule: str = "cosine"  # one of LR_SCHEDULES
    warmup_steps: int = 100
    grad_clip: float = 1.0
    # How the recurrence is differentiated: "autodiff" (JAX's reverse of the scan) or
    # "custom" (dancejax.nn.recurrence: weight gradients as one product each after the
    # backward scan). The same gradients to float rounding; only the speed differs.
    backward: str = "autodiff"
    batch_size: int = 16
    seq_len: int = 120  # frames per training window (4 s at 30 fps)
    steps_per_epoch: int = 50
    epochs: int = 100
    save_every: int = 10
    export_every: int = 10
    seed: int = 0

    def replace(self, **changes: Any) -> "Config":
        """A copy with ``changes`` applied and validated."""
        return from_dict({**to_dict(self), **changes})


_PRESETS: dict[str, dict[str, Any]] = {
    # Exactly the thesis network: 6150 -> 1200 -> 600 -> 172, LSTM 2 x 500, 2 x 500.
    "thesis": dict(
        encoder_sizes=(1200, 600, 172),
        lstm_a_size=500,
        lstm_b_size=500,
        loss="mse+laban-every-4",
        batch_size=32,
        seq_len=120,
        epochs=100,
    ),
    # Smaller, so that it trains on 2 CPU cores in under an hour; Laban on every epoch, a
    # genre input, genres drawn equally and half the windows' music hidden, the compact
    # hearing, and always fed its own output (its own rollouts: no teacher forcing)
    # (EXPERIMENTS.md, sections 9 and 11: the best figures on the held-out songs).
    "default": dict(loss="mse+laban", epochs=40, genre_embedding=8, genre_balance=True,
                    audio_dropout=0.5, audio_features="compact", backward="custom",
                    teacher_forcing=0.0),
    # For tests: seconds on a CPU.
    "tiny": dict(
        recognizer_augment=1,
        encoder_sizes=(32, 16),
        lstm_a_size=16,
        lstm_a_layers=1,
        lstm_b_size=16,
        lstm_b_layers=1,
        batch_size=2,
        seq_len=12,
        steps_per_epoch=2,
        epochs=4,
        save_every=2,
        export_every=2,
        warmup_steps=2,
    ),
}

PRESETS = tuple(_PRESETS)


def get_config(preset: str = "default", **overrides: Any) -> Config:
    """The named preset with ``overrides`` applied. Raises ConfigError on unknown names."""
    if preset not in _PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return from_dict({**to_dict(Config()), **_PRESETS[preset], "preset": preset, **overrides})


def to_dict(config: Config) -> dict[str, Any]:
    """Plain JSON-ready dict (tuples become lists only when dumped)."""
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}


def _check_type(name: str, value: Any, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {name!r}: expected a list, got {type(value).__name__}")
        (item,) = {a for a in typing.get_args(hint) if a is not Ellipsis}
        return tuple(_check_type(name, v, item) for v in value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {name!r}: expected a number, got {value!r}")
        if not math.isfinite(value):  # JSON text may hold NaN and Infinity
            raise ConfigError(f"config key {name!r}: expected a finite number, got {value!r}")
        return float(value)
    if hint in (int, str, bool):
        if not isinstance(value, hint) or (hint is int and isinstance(value, bool)):
            raise ConfigError(f"config key {name!r}: expected {hint.__name__}, got {value!r}")
        return value
    if isinstance(hint, types.UnionType):  # pragma: no cover - no such fields yet
        return value
    raise ConfigError(f"config key {name!r}: unsupported type {hint}")  # pragma: no cover


# Keys added after the first release, with the value that reproduces how a run saved
# before them was trained; a saved config without them gets these values. (The mixture keys
# only matter for a mixture head, which no run saved before them has.)
ADDED_KEYS: dict[str, Any] = {"genre_balance": False, "augment_turn": False,
                              "audio_dropout": 0.0, "genre_conditioning": "input",
                              "cross_genre": 0.0, "genre_dropout": 0.0,
                              "recognizer_augment": 0, "predict_root": False,
                              "beat_pairing": False,
                              "root_weight": 1.0, "contact_weight": 0.5,
                              "backward": "autodiff", "genres": (),
                              "audio_features": "stft", "head": "pose",
                              "mixture_components": 8, "mixture_residual": True,
                              "pose_dropout": 0.0}


def from_dict(data: dict[str, Any]) -> Config:
    """Validate ``data`` and build a Config. Every field must be present, except those of
    :data:`ADDED_KEYS`, which take the value that older runs were trained with."""
    if not isinstance(data, dict):
        raise ConfigError(f"config must be a JSON object, got {type(data).__name__}")
    data = {**ADDED_KEYS, **data}
    hints = typing.get_type_hints(Config)
    names = [f.name for f in dataclasses.fields(Config)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f"unknown config key(s): {', '.join(unknown)}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ConfigError(f"missing config key(s): {', '.join(missing)}")
    values = {n: _check_type(n, data[n], hints[n]) for n in names}
    config = Config(**values)
    _check_values(config)
    return config


def _check_values(c: Config) -> None:
    if c.loss not in LOSSES:
        raise ConfigError(f"config key 'loss': {c.loss!r} is not one of {', '.join(LOSSES)}")
    if c.head not in HEADS:
        raise ConfigError(f"config key 'head': {c.head!r} is not one of {', '.join(HEADS)}")
    if (c.head == "mixture") != c.loss.startswith("nll"):
        raise ConfigError(f"config key 'loss': {c.loss!r} does not fit head {c.head!r} (a "
                          f"mixture head trains by likelihood, 'nll' or 'nll+laban'; a pose "
                          f"head by the others)")
    if c.head == "mixture" and c.backward != "autodiff":
        raise ConfigError("config key 'backward': a mixture head needs 'autodiff'")
    if c.backward not in BACKWARDS:
        raise ConfigError(f"config key 'backward': {c.backward!r} is not one of "
                          f"{', '.join(BACKWARDS)}")
    if c.audio_features not in AUDIO_FEATURES:
        raise ConfigError(f"config key 'audio_features': {c.audio_features!r} is not one of "
                          f"{', '.join(AUDIO_FEATURES)}")
    if c.lr_schedule not in LR_SCHEDULES:
        raise ConfigError(f"config key 'lr_schedule': {c.lr_schedule!r} is not one of "
                          f"{', '.join(LR_SCHEDULES)}")
    if not 0.0 <= c.teacher_forcing <= 1.0:
        raise ConfigError(f"config key 'teacher_forcing': {c.teacher_forcing} is not in [0, 1]")
    if not 0.0 <= c.dropout < 1.0:
        raise ConfigError(f"config key 'dropout': {c.dropout} is not in [0, 1)")
    if c.pose_dropout > 0 and c.head != "mixture":
        raise ConfigError("config key 'pose_dropout' needs head 'mixture'")
    for name in ("audio_dropout", "cross_genre", "genre_dropout", "pose_dropout"):
        if not 0.0 <= getattr(c, name) <= 1.0:
            raise ConfigError(f"config key {name!r}: {getattr(c, name)} is not in [0, 1]")
    if c.genre_conditioning not in GENRE_CONDITIONING:
        raise ConfigError(f"config key 'genre_conditioning': {c.genre_conditioning!r} is not "
                          f"one of {', '.join(GENRE_CONDITIONING)}")
    if c.genre_embedding == 0 and (c.genre_dropout > 0 or c.cross_genre > 0):
        raise ConfigError("config keys 'cross_genre' and 'genre_dropout' need a genre input "
                          "(genre_embedding > 0): without one the genre is only in the music")
    for name in ("audio_dim", "num_joints", "num_genres", "lstm_a_size", "lstm_a_layers",
                 "lstm_b_size", "lstm_b_layers", "mixture_components", "batch_size", "seq_len", "steps_per_epoch",
                 "epochs", "save_every", "export_every"):
        if getattr(c, name) < 1:
            raise ConfigError(f"config key {name!r}: must be at least 1, got {getattr(c, name)}")
    for name in ("condition_length", "genre_embedding", "warmup_steps", "val_songs_per_genre",
                 "val_clips_per_genre", "recognizer_augment"):
        if getattr(c, name) < 0:
            raise ConfigError(f"config key {name!r}: must not be negative, got {getattr(c, name)}")
    if not c.encoder_sizes or min(c.encoder_sizes) < 1:
        raise ConfigError("config key 'encoder_sizes': needs at least one positive size")
    if c.lr <= 0 or c.fps <= 0:
        raise ConfigError("config keys 'lr' and 'fps' must be positive")


def dumps(config: Config) -> str:
    """JSON text of ``config``."""
    return json.dumps(to_dict(config), indent=2, sort_keys=True) + "\n"


def read(path: str | os.PathLike) -> Config:
    """Read and validate a ``config.json``. Raises ConfigError naming ``path`` on any problem
    (missing, unreadable, not UTF-8, not JSON, invalid)."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        cause = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise ConfigError(f"{path}: unreadable ({cause})") from None
    return loads(text, os.fspath(path))


def loads(text: str, source: str = "config") -> Config:
    """Parse and validate JSON text. Raises ConfigError naming ``source`` on any problem."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{source}: not valid JSON ({e})") from None
    try:
        return from_dict(data)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None
