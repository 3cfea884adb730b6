"""``python -m dancejax COMMAND``: every command the README names runs through the
package's ``__main__``; an unknown one is one line and exit code 2."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from dancejax.__main__ import COMMANDS, main


def test_every_command_is_a_main_of_its_own_module():
    assert sorted(COMMANDS) == ["convert", "data", "evaluate", "experiments", "export",
                                "live", "retarget", "view"]
    for name, (module, what) in COMMANDS.items():
        assert callable(importlib.import_module(module).main), name
        assert what


def test_usage_lists_the_commands_and_an_unknown_one_is_refused(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: python -m dancejax COMMAND") and "retarget" in out
    assert main([]) == 2
    assert main(["dance"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown command 'dance'")


def test_a_command_gets_its_own_arguments(capsys):
    with pytest.raises(SystemExit) as e:
        main(["convert", "--help"])
    assert e.value.code == 0
    assert "IN" in capsys.readouterr().out


def test_python_dash_m_runs_it():
    r = subprocess.run([sys.executable, "-m", "dancejax", "data", "--data", "no/such/corpus"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("error: no/such/corpus")
