"""Export a training checkpoint as a small, self-contained inference model (parameters,
config, skeleton and statistics; no optimizer state):

    python -m dancejax export --checkpoint runs/mine [--epoch N] --out models/mine \
        [--dtype bfloat16]

``sample.py --checkpoint models/mine`` and ``python -m dancejax evaluate`` then use it.
A model saved before the music-genre recognizer existed (so ``sample.py`` without
``--genre`` dances genre 0) gets one fitted on its own training songs with
``--recognizer-data DATA`` (the corpus it was trained on; ``--recognizer-augment N``
augmented copies of each song, default the model's ``recognizer_augment``).
``--dtype bfloat16`` stores the parameters in half the bytes (loading casts them back to
float32; the dance moves by the weights' rounding, see the README).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

from dancejax.core import errors, io
from dancejax.nn import checkpoint
from dancejax.corpus import dataset, files
from dancejax.training import checkpointer, loop



class ExportError(errors.DancejaxError, ValueError):
    """An export that cannot be made (a corpus that is not the model's, ...)."""


def with_recognizer(bundle: checkpoint.Bundle, data_root: str | os.PathLike, *,
                    augment: int | None = None,
                    cache_dir: Path | None = None) -> checkpoint.Bundle:
    """``bundle`` with a music-genre recognizer fitted on its training songs by
    :func:`dancejax.training.loop.fit_recognizer`, as training fits one: the songs the model's
    seeded split of ``data_root`` trained on, each heard ``augment`` more times augmented
    (default ``bundle.config.recognizer_augment``; the config records the value used).
    ``data_root`` must be the corpus the model was trained on (its data digest)."""
    data_root = Path(data_root)
    want = bundle.info.get("data_digest")
    if want is not None and files.data_digest(data_root) != want:
        raise ExportError(f"{data_root}: not the corpus this model was trained on (its data "
                          f"digest differs from the model's {str(want)[:12]}...)")
    config = bundle.config if augment is None else bundle.config.replace(
        recognizer_augment=augment)
    corpus = files.discover(data_root)
    if dataset.select_genres(corpus, config.genres) != tuple(bundle.genres):
        raise ExportError(f"{data_root}: its genres {list(corpus.genres)} are not the "
                          f"model's {list(bundle.genres)}")
    parts = dataset.split(corpus, config)
    recog = loop.fit_recognizer(config, {g: parts[g]["train_songs"] for g in bundle.genres},
                                     bundle.genres, cache_dir, log=lambda _: None)
    return dataclasses.replace(bundle, config=config, recognizer=recog)


def export_model(source: str | Path, out: str | Path, *, epoch: int | None = None,
                 overwrite: bool = False, recognizer_data: str | Path | None = None,
                 recognizer_augment: int | None = None,
                 cache_dir: Path | None = None, dtype: str | None = None) -> Path:
    """Parameters and meta of ``source`` (a workdir, checkpoints folder or step folder; with
    ``epoch``, that epoch of a workdir) written to ``out`` (:meth:`checkpoint.Bundle.export`,
    parameters stored in ``dtype`` if given); with ``recognizer_data``, a newly fitted
    music-genre recognizer (:func:`with_recognizer`)."""
    source = Path(source)
    if epoch is not None:
        source = checkpointer.Checkpointer(source).step_dir(epoch)
    bundle = checkpoint.Bundle.load(source)
    if recognizer_data is not None:
        bundle = with_recognizer(bundle, recognizer_data, augment=recognizer_augment,
                                 cache_dir=cache_dir)
    elif recognizer_augment is not None:
        raise ExportError("--recognizer-augment needs --recognizer-data (the corpus to fit on)")
    return bundle.export(out, overwrite=overwrite, dtype=dtype)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax export`` and ``python -m dancejax export`` (run:
    :func:`command`)."""
    p.add_argument("--checkpoint", required=True, help="workdir, checkpoints folder or step folder")
    p.add_argument("--epoch", type=int, help="which epoch of a workdir (default: the latest)")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--recognizer-data", metavar="DATA",
                   help="fit a new music-genre recognizer on the model's training songs in "
                        "DATA (the corpus it was trained on)")
    p.add_argument("--recognizer-augment", type=int, metavar="N",
                   help="augmented copies of each song for --recognizer-data")
    p.add_argument("--dtype", choices=tuple(checkpoint.STORAGE_DTYPES),
                   help="store the parameters in this dtype (bfloat16: half the size; "
                        "default: as trained, float32)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def command(args: argparse.Namespace) -> int:
    path = export_model(args.checkpoint, args.out, epoch=args.epoch, overwrite=args.overwrite,
                        recognizer_data=args.recognizer_data,
                        recognizer_augment=args.recognizer_augment,
                        cache_dir=io.default_cache_dir(), dtype=args.dtype)
    size = sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())
    print(f"exported {path} ({size / 1e6:.1f} MB)")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax export",
                                description=__doc__.split("\n")[0])
    add_arguments(p)
    return errors.run(command, p.parse_args(argv))


if __name__ == "__main__":
    from dancejax.core import entry

    sys.exit(entry.program(main))
