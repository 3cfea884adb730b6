"""Train a dancejax model: python train.py --data data --workdir runs/mine [--config default].

The same command as ``dancejax train`` (its flags:
:func:`dancejax.apps.cli.add_train_arguments`). Kept short on purpose: flags -> Config ->
dancejax.training.loop.train. See README.md, "Training".
"""

import argparse
import sys

from dancejax.apps import cli
from dancejax.core import entry, errors


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="train.py", description="Train a music-to-dance model.")
    cli.add_train_arguments(p)
    return errors.run(cli.train_command, p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(entry.program(main))
