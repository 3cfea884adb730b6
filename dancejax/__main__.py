"""``python -m dancejax ...``: the ``dancejax`` command (:func:`dancejax.apps.cli.console`)."""

import sys

from dancejax.apps import cli

if __name__ == "__main__":
    sys.exit(cli.console())
