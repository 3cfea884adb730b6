"""What the entry scripts share: flags -> Config, and the commands behind them.

Every entry point (``train.py``, ``sample.py``, ``python -m dancejax.evaluate``,
``python -m dancejax.data``) answers bad input with one line naming the file and the cause,
exit code 2 and no traceback; ``--debug`` shows the traceback (:func:`dancejax.errors.run`).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from dancejax import config as config_lib
from dancejax.entry import enable_compilation_cache, program  # where they always were
from dancejax.errors import DancejaxError, run

__all__ = ["UsageError", "enable_compilation_cache", "parse_set", "program", "resume_command",
           "run", "sample_command", "train_command", "train_config"]

# Flag name -> config key, for flags that map one to one.
_TRAIN_FLAGS = {
    "epochs": "epochs", "steps_per_epoch": "steps_per_epoch", "batch_size": "batch_size",
    "seq_len": "seq_len", "lr": "lr", "loss": "loss", "teacher_forcing": "teacher_forcing",
    "condition_length": "condition_length", "save_every": "save_every",
    "export_every": "export_every", "seed": "seed",
}


class UsageError(DancejaxError, ValueError):
    """A flag combination or value that cannot be used."""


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
    if getattr(args, "genres", None):
        overrides["genres"] = tuple(g.strip() for g in args.genres.split(",") if g.strip())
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
    import time

    started = time.monotonic()
    common = {"cache_dir": args.cache, "progress": not args.no_progress,
              "devices": args.devices, "stop_after": getattr(args, "stop_after", None)}
    try:
        if resuming:
            history = train_lib.resume(args.workdir, args.data, epoch=args.resume_from,
                                       epochs=args.epochs, lr=args.lr, **common)
        else:
            history = train_lib.train(config, args.workdir, args.data, force=args.force,
                                      **common)
    except train_lib.TrainError as e:
        if not e.resumable:
            raise
        raise train_lib.TrainError(f"{e} with: {resume_command(args)}") from e
    if history:
        last = history[-1]
        epochs = sum(h["seconds"] for h in history)  # the whole run's, resumed pieces too
        print(f"done: epoch {last['epoch']}, step {last['step']}, "
              f"params_digest {last['params_digest'][:16]}; {epochs:,.0f} s of epochs in "
              f"all, {time.monotonic() - started:,.0f} s this command")
    return 0


def resume_command(args: argparse.Namespace) -> str:
    """The ``train.py --resume`` command line that continues the run ``args`` started
    (its workdir and corpus as absolute paths; the flags a resumed run does not read from
    the workdir: the feature cache, the device count, ``--stop-after``). Multi-host flags
    are left out: each host resumes with its own."""
    import os
    import shlex
    import sys

    prog = sys.argv[0] if os.path.basename(sys.argv[0] or "") == "train.py" else "train.py"
    cmd = ["python", prog, "--resume", "--workdir", os.path.abspath(args.workdir),
           "--data", os.path.abspath(args.data)]
    if args.cache:
        cmd += ["--cache", os.path.abspath(args.cache)]
    for flag in ("devices", "stop_after"):
        if getattr(args, flag, None) is not None:
            cmd += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    if getattr(args, "no_progress", False):
        cmd.append("--no-progress")
    return shlex.join(cmd)


def sample_command(args: argparse.Namespace) -> int:
    """``sample.py``: songs -> BVH files (+ plots, videos); see :func:`sample_lib.sample`."""
    from pathlib import Path

    if (getattr(args, "map", None) or getattr(args, "show_map", False)) and not getattr(
            args, "rig", None):
        raise UsageError("--map and --show-map go with --rig CHARACTER")

    from dancejax import precision, sample_lib

    if args.out is not None:
        if len(args.audio) != 1:
            raise UsageError("--out names one file; for several songs use --out-dir")
        outs = [Path(args.out)]
    else:
        outs = sample_lib.out_paths_for(args.audio, args.out_dir or ".")
    try:
        chosen, why = precision.resolve(getattr(args, "precision", "auto"))
    except ValueError as e:
        raise UsageError(str(e)) from None
    if getattr(args, "debug", False):
        print(f"precision: {chosen} ({why})")
    sample_lib.sample(args.checkpoint, args.audio, outs, overwrite=args.overwrite,
                      precision=chosen,
                      seed=args.seed, temperature=args.temperature, genre=args.genre,
                      fps=args.fps,
                      filter_order=args.filter_order, cutoff=args.cutoff, plot=args.plot,
                      video=args.video, view=args.view, in_place=args.in_place,
                      rig=getattr(args, "rig", None), map_path=getattr(args, "map", None),
                      show_map=getattr(args, "show_map", False))
    return 0
