"""Dance to music: python sample.py SONG... [-o dance.bvh] [--checkpoint RUN].

The same command as ``dancejax sample`` (its flags:
:func:`dancejax.apps.cli.add_sample_arguments`; ``--audio SONG...`` works too). The default
model is the one bundled in the package. Kept short on purpose: flags ->
dancejax.dancing.sampling.sample. See README.md, "Sampling".
"""

import argparse
import sys

from dancejax.apps import cli
from dancejax.core import entry, errors


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="sample.py",
                                description="Generate a dance (BVH) for each song.")
    cli.add_sample_arguments(p)
    return errors.run(cli.sample_command, p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(entry.program(main))
