"""The player page: one offline file with the song inside, small enough for 10 minutes,
its frames decoded exactly, and (where Debian's chromium is installed) a real browser
drawing the figure in the pose BVH forward kinematics gives."""

from __future__ import annotations

import base64
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import make_song
from shared import CHROMIUM, body_attributes, figure_pixels
from dancejax.motion import bvh, skeleton
from dancejax.formats import figure, gltf
from dancejax.apps import view
from dancejax.formats import page as page_lib

REPO = Path(__file__).resolve().parents[2]
CORPUS_CLIP = REPO / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"  # 43 CMU joints


@pytest.fixture(scope="module")
def corpus() -> bvh.Motion:
    if not CORPUS_CLIP.exists():
        pytest.skip("the bundled corpus (data/salsa) is not here")
    return bvh.read(CORPUS_CLIP)


@pytest.fixture(scope="module")
def clip(corpus) -> bvh.Motion:
    """5 s at 120 fps (the page keeps 30 fps), the reference frame dropped."""
    return dataclasses.replace(corpus, values=corpus.values[1:601])


@pytest.fixture(scope="module")
def song(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("song") / "song.wav"
    make_song(path, 5.0, seed=3, sr=8000)
    return path


@pytest.fixture(scope="module")
def page(clip, song, tmp_path_factory) -> Path:
    return page_lib.write_page(clip, tmp_path_factory.mktemp("page") / "dance.html",
                           audio_path=song)


class _Refs(HTMLParser):
    """Every src/href attribute, and the text of every <script> by type and id."""

    def __init__(self):
        super().__init__()
        self.refs, self.scripts, self._open = [], [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.refs += [v for k, v in attrs if k in ("src", "href") and v]
        if tag == "script":
            self._open = (a.get("type"), a.get("id"), [])

    def handle_data(self, data):
        if self._open is not None:
            self._open[2].append(data)

    def handle_endtag(self, tag):
        if tag == "script" and self._open is not None:
            self.scripts.append((self._open[0], self._open[1], "".join(self._open[2])))
            self._open = None


def parse(path: Path) -> _Refs:
    p = _Refs()
    p.feed(path.read_text("utf-8"))
    return p


def module_specifiers(source: str) -> list[str]:
    return re.findall(r"""(?:\bfrom\s*|\bimport\s*\(?\s*)["']([^"']+)["']""", source)


# ----------------------------------------------------------------------------- frames


def test_frames_round_trip_to_a_hundredth_of_a_degree():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 7, 4))
    q[0, :4] = np.eye(4)  # each component the largest in turn ...
    q[1, :4] = -np.eye(4)  # ... and negative
    q[2, 0] = [1e-9, 1, 0, 0]  # a half turn: w ~ 0
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    root = rng.normal(size=(50, 3)) * 100
    target = root[:, [0, 2]] * 0.5
    root[:, 1] = 90.0  # a constant axis
    target[:, 1] = root[:, 2]
    data, scale = page_lib.encode_pose(root, q, target)
    assert len(data) == 50 * (5 + 3 * 7) * 2
    r, q2, t2 = page_lib.decode_pose(data, scale, 7)
    angle = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q * q2, -1)), 0, 1)))
    assert angle.max() < 0.01
    step = np.asarray(scale["step"])
    assert np.all(np.abs(r - root) <= step / 2 + 1e-9)
    np.testing.assert_allclose(t2, target, atol=step.max())
    assert np.all(r[:, 1] == 90.0)
    with pytest.raises(ValueError, match="expected"):
        page_lib.encode_pose(root[:3], q, target)


# ----------------------------------------------------------------------------- the file


def test_page_is_one_offline_file_with_the_song_inside(page, song, clip):
    refs = parse(page)
    for ref in refs.refs:
        assert not re.match(r"(?i)(https?:)?//", ref), ref
    scripts = {(t, i): text for t, i, text in refs.scripts}
    imports = json.loads(scripts[("importmap", None)])["imports"]
    assert set(imports) == {"three", "three/addons/controls/OrbitControls.js"}
    for source in imports.values():
        assert source.startswith("data:text/javascript;base64,")
        js = base64.b64decode(source.split(",", 1)[1]).decode("utf-8")
        assert all(s == "three" for s in module_specifiers(js))  # OrbitControls: 'three'
    assert "three.module.min.js" not in page.read_text()  # nothing loaded by name
    player = scripts[("module", None)]
    assert sorted(set(module_specifiers(player))) == sorted(imports)
    assert not re.search(r"(?i)\bhttps?://", player)

    audio = scripts[("text/plain", "dance-audio")]
    assert base64.b64decode(audio) == song.read_bytes()  # the original file, as it was
    assert 'data-mime="audio/wav"' in page.read_text()
    meta = json.loads(scripts[("application/json", "dance-meta")])
    assert meta["frames"] == 150 and meta["fps"] == pytest.approx(30.0)
    assert meta["names"] == list(clip.names)
    frames = base64.b64decode(scripts[("text/plain", "dance-pose")])
    root, quats, _ = page_lib.decode_pose(frames, meta["root"], clip.num_joints)
    want_root, want_quats = skeleton.motion_to_pose(clip)
    np.testing.assert_allclose(root, want_root[::4], atol=1e-2)
    want_quats = want_quats[::4] / np.linalg.norm(want_quats[::4].astype(np.float64), axis=-1,
                                                   keepdims=True)
    assert np.all(np.abs(np.sum(quats * want_quats, -1)) > 1 - 1e-7)  # within 0.05 degrees
    licence = (REPO / "dancejax" / "formats" / "vendor" / "three" / "LICENSE").read_text()
    assert "MIT" in licence or "Permission is hereby granted" in licence


def test_page_without_song_and_overwrite_rules(clip, tmp_path):
    short = clip  # the page fixture's length: its compiled programs serve again
    out = page_lib.write_page(short, tmp_path / "a.html")
    assert "dance-audio" not in [i for _, i, _ in parse(out).scripts]
    with pytest.raises(FileExistsError):
        page_lib.write_page(short, out)
    page_lib.write_page(short, out, overwrite=True)
    with pytest.raises(page_lib.ViewError, match=r"a\.txt: .*\.html"):
        page_lib.write_page(short, tmp_path / "a.txt")
    with pytest.raises(page_lib.ViewError, match=r"song\.aiff: unknown song type"):
        page_lib.write_page(short, tmp_path / "b.html", audio_path=tmp_path / "song.aiff")
    with pytest.raises(page_lib.ViewError, match="cannot read"):
        page_lib.write_page(short, tmp_path / "b.html", audio_path=tmp_path / "missing.ogg")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.html"]


def _ten_minute_song(path: Path) -> Path:
    """A real 10-minute mono 64 kbit/s Ogg (Opus, constant bit rate) with ffmpeg; without
    ffmpeg, bytes of that size (the page embeds the file's bytes without decoding)."""
    if shutil.which("ffmpeg"):
        subprocess.run(["ffmpeg", "-loglevel", "error", "-y", "-f", "lavfi", "-i",
                        "anullsrc=r=48000:cl=mono:d=600", "-c:a", "libopus", "-b:a", "64k",
                        "-vbr", "off", "-compression_level", "0", "-frame_duration", "60",
                        str(path)], check=True, timeout=120)
    else:
        path.write_bytes(np.random.default_rng(0).bytes(600 * 64000 // 8))
    return path


@pytest.mark.slow
def test_ten_minute_page_stays_under_15_mb(corpus, tmp_path):
    frames, fps = 18_000, 30.0  # 10 minutes
    rng = np.random.default_rng(1)
    t = np.arange(frames)[:, None] / fps
    c = corpus.num_channels
    values = 40 * np.sin(2 * np.pi * rng.uniform(0.2, 2.0, c) * t + rng.uniform(0, 6.3, c))
    values[:, :3] = np.concatenate([150 * np.cos(t / 20), 85 + 3 * np.sin(4 * t),
                                    150 * np.sin(t / 20)], 1)  # travels in a circle
    motion = dataclasses.replace(corpus, values=values, frame_time=1 / fps)
    assert motion.num_joints == 43
    song = _ten_minute_song(tmp_path / "song.ogg")
    out = page_lib.write_page(motion, tmp_path / "ten.html", audio_path=song)
    size = out.stat().st_size
    print(f"10-minute page: {size / 1e6:.2f} MB (song {song.stat().st_size / 1e6:.2f} MB)")
    assert song.stat().st_size >= 0.95 * 600 * 64000 / 8
    assert size < 15e6


# ----------------------------------------------------------------------------- the CLI


def test_cli_writes_a_page_from_bvh_or_glb(clip, song, tmp_path, capsys):
    short = clip
    src = bvh.write(short, tmp_path / "d.bvh.gz")
    out = tmp_path / "d.html"
    assert view.main([str(src), "--audio", str(song), "--out", str(out)]) == 0
    assert out.exists() and "wrote" in capsys.readouterr().out
    assert view.main([str(src), "--out", str(out)]) == 2  # exists
    assert capsys.readouterr().err.count("\n") == 1

    glb = gltf.write_glb(short, tmp_path / "d.glb")
    assert view.main([str(glb), "--out", str(tmp_path / "g.html")]) == 0
    meta = next(text for t, i, text in parse(tmp_path / "g.html").scripts if i == "dance-meta")
    assert json.loads(meta)["names"] == list(short.names)

    for argv, word in (([str(src), "--out", str(tmp_path / "x.png")], "x.png"),
                       ([str(tmp_path / "d.fbx"), "--out", str(tmp_path / "y.html")], "d.fbx"),
                       ([str(src), "--audio", str(tmp_path / "s.aiff"), "--out",
                         str(tmp_path / "z.html")], "s.aiff")):
        assert view.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and word in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.bvh.gz", "d.glb", "d.html",
                                                          "g.html"]


def test_python_m_view_unknown_extension_is_one_line(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-m", "dancejax", "view", str(CORPUS_CLIP), "--out",
                        str(tmp_path / "dance.txt")], capture_output=True, text=True,
                       check=False, timeout=120, cwd=REPO, env=env)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "dance.txt" in r.stderr and ".html" in r.stderr
    assert [p.name for p in tmp_path.iterdir()] in ([], ["default-cache"])  # its jax cache


# ----------------------------------------------------------------------------- a browser


def chromium(page: Path, fragments: list[str], tmp_path: Path) -> list[tuple[np.ndarray, str]]:
    """Headless chromium's screenshot (960x540 RGB) and DOM of ``page#fragment`` for each
    fragment (the browsers run at the same time). A fragment ``""`` opens the page without
    one, in a browser that blocks sound before a click."""
    runs = []
    for k, fragment in enumerate(fragments):
        extra = [] if fragment else ["--autoplay-policy=document-user-activation-required"]
        png = tmp_path / f"shot{k}.png"
        cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader", "--disable-gpu-sandbox", "--no-first-run",
               "--disable-background-networking", "--disable-component-update",
               "--disable-sync", f"--user-data-dir={tmp_path / f'profile{k}'}",
               "--window-size=960,540", "--virtual-time-budget=8000", "--dump-dom",
               f"--screenshot={png}", *extra, f"file://{page}#{fragment}".rstrip("#")]
        runs.append((png, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                           text=True)))
    out = []
    for png, proc in runs:
        dom, err = proc.communicate(timeout=180)
        assert proc.returncode == 0 and png.exists(), err[-2000:]
        with Image.open(png) as im:
            out.append((np.asarray(im.convert("RGB"), np.int16), dom))
    return out


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install "
                                             "chromium): the browser test cannot run")
def test_chromium_draws_the_dance_at_the_shared_moment(page, clip, tmp_path):
    (shot1, dom1), (shot4, dom4), (_, dom_play) = chromium(page, ["t=1", "t=4", ""], tmp_path)
    assert shot1.shape == (540, 960, 3)
    for shot in (shot1, shot4):
        limbs = figure_pixels(shot)
        assert limbs.sum() > 2000  # a figure, not a blank page
        ys, xs = np.nonzero(limbs)
        assert 200 < xs.mean() < 760 and 60 < ys.mean() < 480  # in view, in the middle
    changed = np.abs(shot1 - shot4).sum(-1) > 60
    assert changed.sum() > 1000  # another pose, 3 s later

    attrs = body_attributes(dom1)
    assert attrs["data-state"] == "paused" and float(attrs["data-time"]) == 1.0
    assert attrs["data-frame"] == "30"
    joints = np.asarray(json.loads(attrs["data-joints"].replace("&quot;", '"')))
    want = skeleton.motion_positions(clip)[120]  # 1 s at 120 fps
    height = figure.skeleton_height(skeleton.Skeleton.from_motion(clip))
    np.testing.assert_allclose(joints, want, atol=1e-3 * height)
    assert 'data-time="4.0000"' in dom4

    # Without #t= it plays: here muted (no click yet, and this browser blocks sound before
    # one), with the sound-on button shown.
    attrs = body_attributes(dom_play)
    assert float(attrs["data-time"]) > 1.0, attrs.get("data-time")
    assert re.search(r'<button id="unmute"(?![^>]*hidden)[^>]*>', dom_play)


def test_figure_pixels_sees_only_limb_colours():
    sky = np.full((4, 4, 3), [233, 237, 242], np.int16)
    assert not figure_pixels(sky).any()
    assert figure_pixels(np.array([[figure.COLOURS["left"], figure.COLOURS["right"]]],
                                  np.int16)).all()
