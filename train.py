"""Train a dancejax model: python train.py --data data --workdir runs/mine [--config default].

Kept short on purpose: flags -> Config -> dancejax.training.loop.train. See README.md, "Training".
"""

import argparse
import sys

from dancejax.core import entry, errors
from dancejax.apps import cli


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Train a music-to-dance model.")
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
    args = p.parse_args(argv)
    return errors.run(cli.train_command, args)


if __name__ == "__main__":
    sys.exit(entry.program(main))
