"""Data parallel training: 4 forced CPU devices equal 1, and two processes on localhost.

Each case runs in a subprocess, since the device count is fixed when JAX starts.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import build_corpus
from dancejax.nn import checkpoint

REPO = Path(__file__).resolve().parents[2]
SCRIPT = Path(__file__).parents[1].joinpath("parallel_script.py")


def _env(devices: int) -> dict:
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
               JAX_PLATFORMS="cpu", PYTHONPATH=str(REPO))
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _last_json(text: str) -> dict:
    return json.loads([line for line in text.splitlines() if line.startswith("{")][-1])


@pytest.fixture(scope="module")
def four_vs_one():
    r = subprocess.run([sys.executable, str(SCRIPT), "devices"], env=_env(4),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return _last_json(r.stdout)


def test_four_devices_equal_one(four_vs_one):
    out = four_vs_one
    assert out["devices"] == 4
    assert out["max_param_diff"] <= 1e-5
    for a, b in zip(out["loss_1"], out["loss_4"]):
        assert abs(a - b) <= 1e-5 * max(1.0, abs(a))


def test_two_processes_on_localhost(four_vs_one):
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, str(SCRIPT), "process", str(i), "2", str(port)],
                              env=_env(2), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for i in range(2)]
    outs = []
    for p in procs:
        try:
            stdout, stderr = p.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            pytest.fail("jax.distributed run on localhost did not finish in 240 s")
        assert p.returncode == 0, stderr[-2000:]
        outs.append(_last_json(stdout))
    assert [o["devices"] for o in outs] == [4, 4]  # 2 processes x 2 devices
    assert outs[0]["digest"] == outs[1]["digest"]  # replicated parameters agree
    # ...and equal one process with 4 devices (the same global mesh)
    for a, b in zip(outs[0]["losses"], four_vs_one["loss_4"]):
        assert abs(a - b) <= 1e-5 * max(1.0, abs(a))


def test_train_cli_devices_4_equals_1(tmp_path):
    corpus = build_corpus(tmp_path / "corpus")
    params = {}
    for n in (1, 4):
        workdir = tmp_path / f"run{n}"
        r = subprocess.run([sys.executable, str(REPO / "train.py"), "--data", str(corpus),
                            "--workdir", str(workdir), "--config", "tiny", "--batch-size", "4",
                            "--epochs", "2", "--devices", str(n), "--no-progress",
                            "--cache", str(tmp_path / "cache")],
                           env=_env(4), capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        params[n] = checkpoint.Bundle.load(workdir).params
    import jax

    diffs = jax.tree.leaves(jax.tree.map(lambda a, b: float(np.max(np.abs(a - b))),
                                         params[1], params[4]))
    assert max(diffs) <= 1e-5


def test_devices_more_than_available_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, str(REPO / "train.py"), "--data", str(tmp_path),
                        "--workdir", str(tmp_path / "w"), "--config", "tiny", "--devices", "3"],
                       env=_env(1), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--devices 3" in r.stderr
    assert r.stderr.strip().count("\n") == 0
