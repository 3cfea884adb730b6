"""What the entry scripts share: flags -> Config, and one-line errors with exit code 2.

Every entry point (``train.py``, ``sample.py``, ``python -m dancejax.evaluate``,
``python -m dancejax.data``) answers bad input with one line naming the file and the cause,
exit code 2 and no traceback; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from typing import Any, Callable

from dancejax import config as config_lib

# Flag name -> config key, for flags that map one to one.
_TRAIN_FLAGS = {
    "epochs": "epochs", "steps_per_epoch": "steps_per_epoch", "batch_size": "batch_size",
    "seq_len": "seq_len", "lr": "lr", "loss": "loss", "teacher_forcing": "teacher_forcing",
    "condition_length": "condition_length", "save_every": "save_every",
    "export_every": "export_every", "seed": "seed",
}


class UsageError(ValueError):
    """A flag combination or value that cannot be used."""


def expected_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that mean bad input (answered in one line), not a bug."""
    from dancejax import audio, bvh, checkpoint, data, train_lib

    return (UsageError, config_lib.ConfigError, bvh.BvhError, audio.AudioError,
            data.DataError, checkpoint.CheckpointError, train_lib.TrainError, OSError)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {message}", file=sys.stderr)


def run(command: Callable[[argparse.Namespace], int | None], args: argparse.Namespace) -> int:
    """Run ``command(args)``; expected errors become one line on stderr and exit code 2.
    Warnings (a silent song, say) are one ``warning: ...`` line each."""
    try:
        errors = expected_errors()
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(command(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - sorted below
        if getattr(args, "debug", False) or not isinstance(e, errors):
            raise
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        return 2


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["a=1", "b=x"]`` -> {"a": 1, "b": "x"} (values parsed as JSON when they can be)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def train_config(args: argparse.Namespace) -> config_lib.Config:
    """The Config of a new run: the preset, then --set, then the named flags."""
    overrides = parse_set(getattr(args, "set", []))
    for flag, key in _TRAIN_FLAGS.items():
        value = getattr(args, flag, None)
        if value is not None:
            overrides[key] = value
    return config_lib.get_config(args.config, **overrides)


def train_command(args: argparse.Namespace) -> int:
    from dancejax import train_lib

    resuming = args.resume or args.resume_from is not None
    if resuming and args.force:
        raise UsageError("--force starts over; it cannot be combined with --resume")
    config = None if resuming else train_config(args)
    if args.coordinator or args.num_processes or args.process_id is not None:
        if not (args.coordinator and args.num_processes and args.process_id is not None):
            raise UsageError("multi-host training needs --coordinator, --num-processes and "
                             "--process-id together")
        import jax

        jax.distributed.initialize(args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)
    history = train_lib.train(config, args.workdir, args.data, resume=args.resume,
                              resume_from=args.resume_from,
                              epochs=args.epochs if resuming else None,
                              lr=args.lr if resuming else None, force=args.force,
                              cache_dir=args.cache, progress=not args.no_progress,
                              devices=args.devices)
    if history:
        last = history[-1]
        print(f"done: epoch {last['epoch']}, step {last['step']}, "
              f"params_digest {last['params_digest'][:16]}")
    return 0


def sample_command(args: argparse.Namespace) -> int:
    """``sample.py``: songs -> BVH files (+ plots, videos); see :func:`sample_lib.sample`."""
    from pathlib import Path

    from dancejax import sample_lib

    try:
        if args.out is not None:
            if len(args.audio) != 1:
                raise UsageError("--out names one file; for several songs use --out-dir")
            outs = [Path(args.out)]
        else:
            outs = sample_lib.out_paths_for(args.audio, args.out_dir or ".")
        sample_lib.sample(args.checkpoint, args.audio, outs, overwrite=args.overwrite,
                          seed=args.seed, genre=args.genre, fps=args.fps,
                          filter_order=args.filter_order, cutoff=args.cutoff, plot=args.plot,
                          video=args.video)
    except sample_lib.SampleError as e:
        if args.debug:
            raise
        raise UsageError(str(e)) from None
    return 0
