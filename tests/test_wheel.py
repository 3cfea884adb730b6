"""The wheel as a user gets it: built from the package's files alone, installed into a fresh
virtual environment that cannot see this checkout, and run from an empty folder:
`dancejax sample` on an example song with the bundled model (inside the wheel),
`dancejax live --fast --bvh`, `dancejax view`, `dancejax retarget`, `Dancer.load()` with no
path, `dancejax --version`.

To stay fast and offline it builds without build isolation (the test environment's
setuptools, from the `dev` extra) and lends the fresh environment this one's installed
dependencies: a `.pth` line naming this environment's site-packages. A path line in a
`.pth` file only extends `sys.path` (the `.pth` files in that folder, this checkout's
editable-install finder among them, do not run), and the wheel's dancejax comes first.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

import dancejax
from dancejax.motion import bvh

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
SONG = REPO / "examples" / "samba_isobel_30s.ogg"
RIG = REPO / "examples" / "character.glb"
MAX_WHEEL_BYTES = 40_000_000


def _run(cmd, *, cwd=None, env=None, timeout=600) -> subprocess.CompletedProcess:
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))}\n{r.stdout}\n{r.stderr}"
    return r


def _build_wheel(tmp_path: Path) -> Path:
    """The wheel of a copy of the package's own files (the build writes nothing into the
    checkout)."""
    try:
        import setuptools
    except ImportError:
        pytest.skip("no setuptools here: pip install -e '.[dev]' brings it")
    if int(setuptools.__version__.split(".")[0]) < 77:
        pytest.skip(f"setuptools {setuptools.__version__} < 77: pip install -e '.[dev]'")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    shutil.copytree(REPO / "dancejax", src / "dancejax",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
          "-w", dist, src])
    (wheel,) = dist.glob("dancejax-*.whl")
    return wheel


def test_the_wheel_installs_and_dances_from_an_empty_folder(tmp_path):
    wheel = _build_wheel(tmp_path)
    size = wheel.stat().st_size
    assert size <= MAX_WHEEL_BYTES, f"{wheel.name}: {size / 1e6:.1f} MB"
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        entry_points = next(z.read(n).decode() for n in names
                            if n.endswith(".dist-info/entry_points.txt"))
    bundled = {n for n in names if n.startswith("dancejax/models/default/")}
    assert "dancejax/models/default/meta/meta.json" in bundled  # config, stats, recognizer
    assert any(n.startswith("dancejax/models/default/params/ocdbt") for n in bundled)
    assert {"dancejax/formats/player.js", "dancejax/apps/cli.py",
            "dancejax/evaluate/__main__.py"} <= names
    assert "dancejax = dancejax.apps.cli:console" in entry_points

    # A fresh environment with the wheel alone, then this one's dependencies lent to it.
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv])
    py = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", py, "install", "-q", "--no-deps", wheel])
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
                .stdout.strip())
    ours = sysconfig.get_paths()
    (site / "lent-dependencies.pth").write_text(
        "".join(f"{p}\n" for p in dict.fromkeys((ours["purelib"], ours["platlib"]))))

    home = tmp_path / "empty"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["DANCEJAX_CACHE"] = str(tmp_path / "user-cache")  # not the user's ~/.cache
    exe = shutil.which("dancejax", path=env["PATH"])
    assert exe is not None and Path(exe).parent == venv / "bin"

    def dj(*args):
        return _run(["dancejax", *args], cwd=home, env=env)

    assert dj("--version").stdout.strip() == f"dancejax {dancejax.__version__}"
    where = _run([py, "-c", "import dancejax, sys; from dancejax.nn import checkpoint; "
                  "d = dancejax.Dancer.load(); print(dancejax.__file__); "
                  "print(checkpoint.bundled_model()); print(d.bundle.genres)"],
                 cwd=home, env=env).stdout.split("\n")
    assert Path(where[0]).is_relative_to(site), where  # the wheel's copy, not the checkout's
    assert Path(where[1]) == site / "dancejax" / "models" / "default"
    assert where[2] == "('indian', 'salsa')"

    shutil.copy2(SONG, home / SONG.name)
    shutil.copy2(RIG, home / RIG.name)
    r = dj("sample", SONG.name, "--genre", "salsa", "-o", "dance.bvh")
    assert "wrote dance.bvh (900 frames" in r.stdout
    r = dj("live", "--audio", SONG.name, "--fast", "--bvh", "live.bvh", "--quiet")
    assert "wrote live.bvh (900 frames" in r.stderr
    dj("view", "dance.bvh", "--audio", SONG.name, "--out", "dance.html")
    dj("retarget", "dance.bvh", "--rig", RIG.name, "--out", "on_rig.glb")
    assert sorted(p.name for p in home.iterdir()) == sorted(
        ["dance.bvh", "live.bvh", "dance.html", "on_rig.glb", SONG.name, RIG.name])
    for name in ("dance.bvh", "live.bvh"):
        motion = bvh.read(home / name)
        assert motion.num_frames == 900 and motion.num_joints == 43, name
    assert (home / "dance.html").stat().st_size > 100_000
    assert (home / "on_rig.glb").read_bytes()[:4] == b"glTF"
