"""The `dancejax` command: its subcommands, each with the one set of flags that
`python -m dancejax.X`, `train.py` and `sample.py` share; `--version`; and the public API of
`import dancejax` (light: no JAX until a name is used)."""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import dancejax
from dancejax.apps import cli

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def _help(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    return capsys.readouterr().out


def _flags(text: str) -> set[str]:
    """The flags (``-o``, ``--out``, ...) and positional words that a --help text's usage
    and argument lists name (not its description, which may differ)."""
    usage = re.sub(r"^usage: (python -m \S+|dancejax \S+|\S+\.py)", "", text.split("\n\n")[0])
    lists = text[min(text.index(s) for s in ("\npositional arguments:", "\noptions:")
                     if s in text):]
    return set(re.findall(r"(?<![\w-])--?[a-z][a-z0-9-]*", usage + lists)) | set(
        re.findall(r"(?<=\s)([A-Z][A-Z_.]*)(?=[\s\]]|$)", usage))


def _script_main(name: str):
    spec = importlib.util.spec_from_file_location(name.replace(".", "_"), REPO / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_version_and_the_list_of_commands(capsys):
    assert _help(cli.main, ["--version"], capsys).strip() == f"dancejax {dancejax.__version__}"
    text = _help(cli.main, ["--help"], capsys)
    for c in cli.COMMANDS:
        assert re.search(rf"^\s+{c.name}\b", text, re.M), c.name
    assert cli.main is not None and len({c.name for c in cli.COMMANDS}) == len(cli.COMMANDS)
    for name in ("sample", "train", "live", "view", "convert", "retarget", "evaluate", "data",
                 "export"):
        assert name in {c.name for c in cli.COMMANDS}


def test_each_subcommand_has_the_flags_of_its_own_entry_point(capsys):
    """`dancejax X --help` lists exactly the flags of `python -m dancejax.X --help` (or of
    train.py / sample.py): one parser, defined once by the command's module."""
    own = {"sample": _script_main("sample.py"), "train": _script_main("train.py")}
    for c in cli.COMMANDS:
        main = own.get(c.name) or importlib.import_module(c.module).main
        ours = _help(cli.main, [c.name, "--help"], capsys)
        theirs = _help(main, ["--help"], capsys)
        assert ours.startswith(f"usage: dancejax {c.name} ")
        assert _flags(ours) == _flags(theirs), c.name
        assert callable(getattr(importlib.import_module(c.module), c.run))
    assert "--out" in _flags(_help(cli.main, ["sample", "--help"], capsys)) >= {"-o", "SONG"}


def test_the_parser_builds_only_the_command_asked_for():
    everything = cli.parser("*")
    assert everything.parse_args(["convert", "a.bvh", "b.glb"]).dst == "b.glb"
    none = cli.parser(None)  # `dancejax --help`: the list, no subcommand's module imported
    with pytest.raises(SystemExit):
        none.parse_args(["convert", "a.bvh", "b.glb"])  # no flags were added to `convert`


def test_python_m_dancejax_is_the_command_and_a_bad_subcommand_is_usage():
    r = subprocess.run([sys.executable, "-m", "dancejax", "--version"], capture_output=True,
                       text=True, timeout=120, env=ENV)
    assert r.returncode == 0 and r.stdout.strip() == f"dancejax {dancejax.__version__}"
    r = subprocess.run([sys.executable, "-m", "dancejax", "dance-badly"], capture_output=True,
                       text=True, timeout=120, env=ENV)
    assert r.returncode == 2 and "invalid choice: 'dance-badly'" in r.stderr
    r = subprocess.run([sys.executable, "-m", "dancejax", "convert", "a.txt", "b.glb"],
                       capture_output=True, text=True, timeout=120, env=ENV)
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "a.txt" in r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr


def test_import_dancejax_is_light_and_every_public_name_resolves():
    code = ("import sys, dancejax; names = dancejax.__all__; "
            "print(sorted(m for m in ('jax', 'numpy', 'flax', 'librosa') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env=ENV)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr
    for name in dancejax.__all__:
        assert getattr(dancejax, name) is not None, name
    assert set(dancejax.__all__) <= set(dir(dancejax))
    assert dancejax.Bundle is importlib.import_module("dancejax.nn.checkpoint").Bundle
    assert dancejax.bvh.read is importlib.import_module("dancejax.motion.bvh").read
    assert callable(dancejax.retarget_file)
    assert callable(dancejax.retarget.retarget)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        dancejax.nope  # noqa: B018
