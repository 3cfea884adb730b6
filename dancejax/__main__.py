"""``python -m dancejax COMMAND [ARGS]``: every command of the package, by name.

Each command is the ``main`` of the module that owns it (this file only finds it, and
imports nothing until a command is named); ``python -m dancejax COMMAND --help`` shows its
flags. ``train.py`` and ``sample.py`` at the top of the repository are the other two.
"""

from __future__ import annotations

import importlib
import sys

# command -> (the module whose main(argv) runs it, what it does)
COMMANDS = {
    "live": ("dancejax.apps.live", "dance to music as it plays (a file, a device, stdin)"),
    "convert": ("dancejax.apps.convert", "a dance from BVH to glb or back"),
    "view": ("dancejax.apps.view", "a dance as a page for any browser"),
    "retarget": ("dancejax.apps.retarget", "a dance onto another humanoid rig"),
    "evaluate": ("dancejax.evaluate.__main__", "measure a trained model"),
    "data": ("dancejax.corpus.summary", "a corpus's summary; its music features prepared"),
    "export": ("dancejax.training.export", "a run's model without its optimizer state"),
    "experiments": ("dancejax.training.experiments", "a run's record; the curves of runs"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {what}" for name, (_, what) in COMMANDS.items())
    return f"usage: python -m dancejax COMMAND [ARGS]\n\ncommands:\n{rows}\n"


def main(argv: list[str] | None = None) -> int:
    """Run the command ``argv[0]`` with the rest of ``argv``; 2 for an unknown one."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), end="")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r}\n\n{usage()}", end="", file=sys.stderr)
        return 2
    from dancejax.core import entry

    module = importlib.import_module(COMMANDS[name][0])
    return entry.program(lambda: module.main(rest))


if __name__ == "__main__":
    sys.exit(main())
