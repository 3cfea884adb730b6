"""Export a training checkpoint as a small, self-contained inference model (parameters,
config, skeleton and statistics; no optimizer state):

    python -m dancejax.export --checkpoint runs/mine [--epoch N] --out models/mine

``sample.py --checkpoint models/mine`` and ``python -m dancejax.evaluate`` then use it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dancejax import checkpoint, errors


def export_model(source: str | Path, out: str | Path, *, epoch: int | None = None,
                 overwrite: bool = False) -> Path:
    """Parameters and meta of ``source`` (a workdir, checkpoints folder or step folder; with
    ``epoch``, that epoch of a workdir) written to ``out`` (:meth:`checkpoint.Bundle.export`)."""
    source = Path(source)
    if epoch is not None:
        source = checkpoint.Checkpointer(source).step_dir(epoch)
    return checkpoint.Bundle.load(source).export(out, overwrite=overwrite)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax.export",
                                description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="workdir, checkpoints folder or step folder")
    p.add_argument("--epoch", type=int, help="which epoch of a workdir (default: the latest)")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--debug", action="store_true")
    args = p.parse_args(argv)

    def command(a):
        path = export_model(a.checkpoint, a.out, epoch=a.epoch, overwrite=a.overwrite)
        print(f"exported {path}")

    return errors.run(command, args)


if __name__ == "__main__":
    sys.exit(main())
