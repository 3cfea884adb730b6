"""``python -m dancejax ...``: the ``dancejax`` command (:func:`dancejax.cli.console`)."""

import sys

from dancejax import cli

if __name__ == "__main__":
    sys.exit(cli.console())
