"""The ``dancejax`` command, and the commands behind ``train.py`` and ``sample.py``.

``dancejax SUBCOMMAND ...`` (the console script; also ``python -m dancejax``) runs one of
:data:`COMMANDS`. Each subcommand's flags are defined once, by a function of the module that
owns the command (``live.add_arguments``, ...), which ``python -m dancejax.X``,
``train.py`` and ``sample.py`` use as well; only the chosen subcommand's module is imported,
so ``dancejax --help`` and ``dancejax --version`` are quick.

Every entry point answers bad input with one line naming the file and the cause, exit code 2
and no traceback; ``--debug`` shows the traceback (:func:`dancejax.core.errors.run`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence
from typing import Any, NamedTuple

from dancejax import __version__
from dancejax.core import config as config_lib
from dancejax.core.entry import program
from dancejax.core.errors import DancejaxError, run

__all__ = ["COMMANDS", "Command", "UsageError", "add_sample_arguments", "add_train_arguments",
           "console", "main", "parser", "parse_set", "resume_command", "sample_command",
           "train_command", "train_config"]


class Command(NamedTuple):
    """A subcommand of ``dancejax``: ``module``'s function ``add`` adds its flags to a
    parser, its function ``run`` runs it with the parsed flags (returns the exit code)."""

    name: str
    module: str
    add: str
    run: str
    summary: str  # one line in `dancejax --help`


# The subcommands, in the order `dancejax --help` lists them: adding one is one line.
COMMANDS = (
    Command("sample", "dancejax.apps.cli", "add_sample_arguments", "sample_command",
            "dance to songs: SONG... -> BVH or glb files (sample.py)"),
    Command("live", "dancejax.apps.live", "add_arguments", "session",
            "dance to music as it plays: a file, a sound device or stdin"),
    Command("view", "dancejax.apps.view", "add_arguments", "command",
            "a dance as a page that plays in any browser"),
    Command("convert", "dancejax.apps.convert", "add_arguments", "command",
            "convert a dance between BVH and glb"),
    Command("retarget", "dancejax.apps.retarget", "add_arguments", "command",
            "put a dance on another character's rig"),
    Command("train", "dancejax.apps.cli", "add_train_arguments", "train_command",
            "train a model on a corpus (train.py)"),
    Command("evaluate", "dancejax.evaluate.__main__", "add_arguments", "evaluate_command",
            "score a model's dances against real motion"),
    Command("data", "dancejax.corpus.summary", "add_arguments", "command",
            "inspect or prepare a dance corpus"),
    Command("export", "dancejax.training.export", "add_arguments", "command",
            "export a training checkpoint as a small inference model"),
    Command("experiments", "dancejax.training.experiments", "add_arguments", "command",
            "a run's record and curves"),
    Command("blender", "dancejax.apps.blender", "add_arguments", "run",
            "the Blender add-on: build OUT.zip (and what it runs: info, dance)"),
)


def _function(c: Command, which: str):
    return getattr(importlib.import_module(c.module), which)


def parser(chosen: str | None = None) -> argparse.ArgumentParser:
    """The parser of ``dancejax``: every subcommand listed; the flags of ``chosen`` only
    (all of them with ``chosen="*"``), so that only its module is imported."""
    p = argparse.ArgumentParser(
        prog="dancejax", description="Learn to dance from music: songs in, dances out.",
        epilog="dancejax COMMAND --help tells each command's flags.")
    p.add_argument("--version", action="version", version=f"dancejax {__version__}")
    sub = p.add_subparsers(dest="dancejax_command", metavar="COMMAND", required=True)
    for c in COMMANDS:
        s = sub.add_parser(c.name, help=c.summary, description=c.summary)
        s.set_defaults(dancejax_run=c)
        if chosen in (c.name, "*"):
            _function(c, c.add)(s)
    return p


def _chosen(argv: Sequence[str]) -> str | None:
    """The subcommand that ``argv`` names (its first word that is not a flag), if any."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in {c.name for c in COMMANDS} else None


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    argv = list(sys.argv[1:] if argv is None else argv)
    return parser(_chosen(argv)).parse_args(argv)


def _run(args: argparse.Namespace) -> int:
    c = args.dancejax_run
    return run(_function(c, c.run), args)


def main(argv: Sequence[str] | None = None) -> int:
    """``dancejax ARGS`` as a call (what the tests run): the exit code; changes no global
    setting (the program, :func:`console`, also keeps compiled programs on disk)."""
    return _run(_parse(argv))


def console(argv: Sequence[str] | None = None) -> int:
    """The ``dancejax`` program (the console script, ``python -m dancejax``): the flags are
    read first (``--help``, ``--version`` and usage errors answer before JAX loads), then
    the command runs through :func:`dancejax.core.entry.program`."""
    args = _parse(argv)
    return program(lambda: _run(args))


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


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax train`` and ``train.py`` (run: :func:`train_command`)."""
    p.add_argument("--data", default="data", help="corpus folder: <genre>/motion, <genre>/music")
    p.add_argument("--config", default="default", help="preset: tiny, default or thesis")
    p.add_argument("--workdir", required=True, help="run folder (checkpoints, logs, samples)")
    p.add_argument("--epochs", type=int)
    p.add_argument("--steps-per-epoch", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--seq-len", type=int, help="frames per training window")
    p.add_argument("--lr", type=float, help="learning rate (also when resuming)")
    p.add_argument("--loss", help="mse, laban, mse+laban or mse+laban-every-4")
    p.add_argument("--teacher-forcing", type=float, help="probability of feeding the true pose")
    p.add_argument("--condition-length", type=int, help="acLSTM schedule length (0 = off)")
    p.add_argument("--save-every", type=int, help="checkpoint every N epochs (default 10)")
    p.add_argument("--export-every", type=int, help="write a validation BVH every N epochs")
    p.add_argument("--seed", type=int)
    p.add_argument("--genres", metavar="G1,G2",
                   help="train on these genres of the corpus only (default: all)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any other config key, e.g. --set genre_embedding=8")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    p.add_argument("--resume-from", type=int, metavar="EPOCH", help="restart from this epoch")
    p.add_argument("--stop-after", type=int, metavar="EPOCH",
                   help="end after this epoch (the schedule still spans --epochs); "
                        "continue later with --resume")
    p.add_argument("--force", action="store_true", help="start over in a workdir of another run")
    p.add_argument("--devices", type=int, help="devices sharing each batch (default: all)")
    p.add_argument("--coordinator", metavar="HOST:PORT", help="multi-host: process 0's address")
    p.add_argument("--num-processes", type=int, help="multi-host: how many processes")
    p.add_argument("--process-id", type=int, help="multi-host: this process's index")
    p.add_argument("--cache", help="feature cache folder (default ~/.cache/dancejax)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def train_command(args: argparse.Namespace) -> int:
    from dancejax.training import loop
    from dancejax.training.workdir import TrainError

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
            history = loop.resume(args.workdir, args.data, epoch=args.resume_from,
                                  epochs=args.epochs, lr=args.lr, **common)
        else:
            history = loop.train(config, args.workdir, args.data, force=args.force, **common)
    except TrainError as e:
        if not e.resumable:
            raise
        raise TrainError(f"{e} with: {resume_command(args)}") from e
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

    name = os.path.basename(sys.argv[0] or "")
    if name == "dancejax" or (name == "__main__.py" and "dancejax" in sys.argv[0]):
        cmd = ["dancejax", "train"]  # the console script (or python -m dancejax)
    else:
        cmd = ["python", sys.argv[0] if name == "train.py" else "train.py"]
    cmd += ["--resume", "--workdir", os.path.abspath(args.workdir),
           "--data", os.path.abspath(args.data)]
    if args.cache:
        cmd += ["--cache", os.path.abspath(args.cache)]
    for flag in ("devices", "stop_after"):
        if getattr(args, flag, None) is not None:
            cmd += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    if getattr(args, "no_progress", False):
        cmd.append("--no-progress")
    return shlex.join(cmd)


def add_sample_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax sample`` and ``sample.py`` (run: :func:`sample_command`)."""
    from dancejax.dancing.post import DEFAULT_CUTOFF_HZ, DEFAULT_FILTER_ORDER

    p.add_argument("songs", nargs="*", metavar="SONG", help="songs: wav, flac, ogg or mp3")
    p.add_argument("--audio", nargs="+", default=[], metavar="SONG",
                   help="more songs (as sample.py has always taken them)")
    out = p.add_mutually_exclusive_group()
    out.add_argument("-o", "--out", metavar="FILE",
                     help="the dance file (one song): .bvh, .bvh.gz or .glb (glTF)")
    out.add_argument("--out-dir", metavar="DIR",
                     help="folder for DIR/<song name>.bvh (default: the current folder)")
    p.add_argument("--checkpoint", metavar="MODEL",
                   help="exported model, step folder, checkpoints folder or training workdir "
                        "(default: the bundled model)")
    p.add_argument("--genre", help="dance in this genre (default: the genre heard in each song)")
    p.add_argument("--in-place", action="store_true",
                   help="keep the dancer on the spot (the root does not travel)")
    p.add_argument("--rig", metavar="CHARACTER",
                   help="dance on this character: a .bvh (first frame = rest pose) or a "
                        "skinned .glb (with --out x.glb its mesh dances too)")
    p.add_argument("--map", metavar="FILE.json",
                   help='with --rig: bone map overrides, {"rig joint": "dance joint" or null}')
    p.add_argument("--show-map", action="store_true", help="with --rig: print the bone map")
    p.add_argument("--seed", type=int, default=0,
                   help="another dance for each seed, the same for the same seed (a sampling "
                        "model's draws; the seed pose varied slightly unless 0)")
    p.add_argument("--temperature", type=float, default=1.0,
                   help="a sampling model's noise: 1 as trained (default), 0 its most likely "
                        "dance, between: calmer")
    p.add_argument("--fps", type=int, choices=(30, 120), help="BVH frame rate (default 30)")
    p.add_argument("--filter-order", type=int, default=DEFAULT_FILTER_ORDER,
                   help="Butterworth low-pass order (default %(default)s)")
    p.add_argument("--cutoff", type=float, default=DEFAULT_CUTOFF_HZ,
                   help="low-pass cutoff in Hz, 0 = no filter (default %(default)s)")
    p.add_argument("--no-beat-sync", action="store_true",
                   help="keep the model's own timing (default: each dance re-timed, 0.8-1.25x, "
                        "so that its movements stop and turn on the song's beats)")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("--plot", action="store_true",
                   help="also NAME.png: angular velocity, acceleration, jerk")
    p.add_argument("--video", action="store_true",
                   help="also NAME.mp4: the figure in 3D with the music (NAME.gif without ffmpeg)")
    p.add_argument("--view", action="store_true",
                   help="also NAME.html: the dance in 3D with the song, in any browser")
    p.add_argument("--precision", choices=("auto", "f32", "bf16"), default="auto",
                   help="matrix products in f32, or bf16 with f32 sums; auto (default): "
                        "bf16 where the hardware multiplies bf16 natively")
    p.add_argument("--debug", action="store_true",
                   help="show tracebacks, the precision chosen and the beat sync's figures")


def sample_command(args: argparse.Namespace) -> int:
    """``dancejax sample``, ``sample.py``: songs -> BVH files (+ plots, videos); see
    :func:`dancejax.dancing.sampling.sample`."""
    from pathlib import Path

    songs = [*getattr(args, "songs", []), *(getattr(args, "audio", None) or [])]
    if not songs:
        raise UsageError("no song given: dancejax sample SONG... (or --audio SONG...)")
    if (getattr(args, "map", None) or getattr(args, "show_map", False)) and not getattr(
            args, "rig", None):
        raise UsageError("--map and --show-map go with --rig CHARACTER")

    from dancejax.nn import precision
    from dancejax.dancing import sampling

    if args.out is not None:
        if len(songs) != 1:
            raise UsageError("--out names one file; for several songs use --out-dir")
        outs = [Path(args.out)]
    else:
        outs = sampling.out_paths_for(songs, args.out_dir or ".")
    try:
        chosen, why = precision.resolve(getattr(args, "precision", "auto"))
    except ValueError as e:
        raise UsageError(str(e)) from None
    if getattr(args, "debug", False):
        print(f"precision: {chosen} ({why})")
    sampling.sample(args.checkpoint, songs, outs, overwrite=args.overwrite,
                      precision=chosen,
                      seed=args.seed, temperature=args.temperature, genre=args.genre,
                      fps=args.fps,
                      filter_order=args.filter_order, cutoff=args.cutoff, plot=args.plot,
                      video=args.video, view=args.view, in_place=args.in_place,
                      rig=getattr(args, "rig", None), map_path=getattr(args, "map", None),
                      show_map=getattr(args, "show_map", False),
                      beat_sync=not getattr(args, "no_beat_sync", False),
                      debug=getattr(args, "debug", False))
    return 0
