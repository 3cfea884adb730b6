"""Keep a training run's record in the repo, and plot runs' curves side by side:

    python -m dancejax experiments record WORKDIR experiments/NAME [--overwrite]
    python -m dancejax experiments curves --out PNG NAME=WORKDIR [NAME=WORKDIR ...]
        [--key val_loss] [--until-step N] [--overwrite]

``record`` copies the small files of a workdir (``config.json``, ``history.jsonl`` and,
where the run has them, ``results.json`` and ``pairing.json``) into ``experiments/NAME/``,
so that anyone can check a table row against its run without its checkpoints (hundreds
of MB). ``curves`` draws one history key (default the validation loss) by step, one line
per run: the thesis's Fig. 6.9 (teacher forcing 0% against 30%) is one such plot.

Every file is written whole or not at all, and an existing file that differs is replaced
only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from dancejax.core import errors, io
from dancejax.formats import viz
from dancejax.training import workdir as wd

__all__ = ["RECORD_FILES", "ExperimentError", "add_arguments", "command", "curves", "main",
           "plot_curves", "record"]

RECORD_FILES = ("config.json", "history.jsonl", "results.json", "pairing.json")
_REQUIRED = ("config.json", "history.jsonl")


class ExperimentError(errors.DancejaxError, ValueError):
    """A workdir without a run's record, or a record that would overwrite another."""


def record(workdir: str | os.PathLike, dest: str | os.PathLike, *,
           overwrite: bool = False) -> list[Path]:
    """Copy the run record of ``workdir`` into ``dest``; returns the files written.

    ``config.json`` and ``history.jsonl`` must be there; ``results.json`` (the evaluate
    output, if it was written into the workdir) and ``pairing.json`` are copied when
    present. A file of ``dest`` with the same bytes is left as it is; one that differs is
    an error unless ``overwrite``; nothing is written when any check fails.
    """
    src, dest = Path(workdir), Path(dest)
    missing = [n for n in _REQUIRED if not (src / n).is_file()]
    if missing:
        raise ExperimentError(f"{src}: not a training run (no {', '.join(missing)})")
    names = [n for n in RECORD_FILES if (src / n).is_file()]
    blobs = {n: (src / n).read_bytes() for n in names}
    wd.read_history(src)  # a damaged history is an error here, not a surprise later
    clash = [n for n in names if (dest / n).is_file() and (dest / n).read_bytes() != blobs[n]]
    if clash and not overwrite:
        raise ExperimentError(f"{dest}: {', '.join(clash)} already there and different; pass "
                              f"--overwrite to replace")
    dest.mkdir(parents=True, exist_ok=True)
    written = []
    for n in names:
        if not (dest / n).is_file() or (dest / n).read_bytes() != blobs[n]:
            io.write_bytes(dest / n, blobs[n], overwrite=True)
            written.append(dest / n)
    return written


def plot_curves(histories: Mapping[str, Sequence[dict]], path: str | os.PathLike, *,
                key: str = "val_loss", until_step: int | None = None,
                title: str | None = None, overwrite: bool = False) -> Path:
    """PNG of ``key`` against the training step, one line per run (``histories``: name ->
    the records of its ``history.jsonl``), up to ``until_step`` (default: all). Raises
    ExperimentError for a run without ``key`` in any record."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not histories:
        raise ExperimentError("no run to plot")
    lines = {}
    for name, hist in histories.items():
        pts = [(h["step"], h[key]) for h in hist if key in h and "step" in h
               and (until_step is None or h["step"] <= until_step)]
        if not pts:
            raise ExperimentError(f"run {name!r}: no record with {key!r}"
                                  + (f" up to step {until_step}" if until_step else ""))
        lines[name] = pts
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    for name, pts in lines.items():
        steps, values = zip(*pts)
        ax.plot(steps, values, marker="o", ms=3, lw=1.2, label=name)
    ax.set_xlabel("training step")
    ax.set_ylabel(key.replace("_", " "))
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or f"{key.replace('_', ' ')} by step")
    return viz.save_png(fig, path, overwrite=overwrite)


def curves(runs: Mapping[str, str | os.PathLike], path: str | os.PathLike, **kwargs) -> Path:
    """:func:`plot_curves` of the runs whose workdirs (or records) ``runs`` names."""
    histories = {}
    for name, folder in runs.items():
        folder = Path(folder)
        if not (folder / wd.HISTORY).is_file():
            raise ExperimentError(f"{folder}: no {wd.HISTORY} (not a run or its record)")
        histories[name] = wd.read_history(folder)
    return plot_curves(histories, path, **kwargs)


def _named(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep or not name or not folder:
            raise ExperimentError(f"{item!r}: expected NAME=FOLDER")
        out[name] = folder
    return out


def command(args: argparse.Namespace) -> int:
    """``dancejax experiments`` with its parsed flags (:func:`add_arguments`)."""
    if args.what == "record":
        written = record(args.workdir, args.dest, overwrite=args.overwrite)
        print(f"{args.dest}: {len(written)} file(s) written"
              + (f" ({', '.join(p.name for p in written)})" if written else " (up to date)"))
    else:
        out = curves(_named(args.runs), args.out, key=args.key, until_step=args.until_step,
                     title=args.title, overwrite=args.overwrite)
        print(f"wrote {out}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax experiments`` and ``python -m dancejax experiments``."""
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("record", help="copy a run's small files into experiments/NAME")
    r.add_argument("workdir", help="the training run's folder")
    r.add_argument("dest", help="the record's folder, e.g. experiments/NAME")
    c = sub.add_parser("curves", help="plot a history key by step, one line per run")
    c.add_argument("runs", nargs="+", metavar="NAME=FOLDER",
                   help="a run's workdir or record, with its name in the legend")
    c.add_argument("--out", required=True, help="the PNG to write")
    c.add_argument("--key", default="val_loss", help="history key (default %(default)s)")
    c.add_argument("--until-step", type=int, help="plot up to this step")
    c.add_argument("--title")
    for q in (r, c):
        q.add_argument("--overwrite", action="store_true", help="replace what differs")
        q.add_argument("--debug", action="store_true", help="show tracebacks")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax experiments",
                                description=__doc__.split("\n")[0])
    add_arguments(p)
    return errors.run(command, p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())  # nothing compiled here: no compilation cache
