"""python -m dancejax live: OSC frames in order, the live page in a real browser over the
WebSocket, Ctrl-C mid-stream, raw PCM on stdin, a sound device, bad flags. The server's
own tests (a stalled client): tests/apps/test_live_sinks.py."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from dancejax.motion import bvh, skeleton
from dancejax.formats import page
from dancejax.nn import checkpoint
from dancejax.dancing import dancer
from dancejax.apps import live, live_sinks

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "dancejax" / "models" / "default"
SONG = REPO / "examples" / "samba_isobel_30s.ogg"
sys.path.insert(0, str(Path(__file__).parents[1]))  # tests/shared.py
from shared import CHROMIUM, body_attributes, figure_pixels  # noqa: E402


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    """4 s of the bundled song at 44.1 kHz, 16-bit stereo (what stdin gets too)."""
    y, sr = sf.read(SONG, dtype="int16", always_2d=True)
    path = tmp_path_factory.mktemp("live") / "clip.wav"
    sf.write(path, y[sr * 3:sr * 7], sr, subtype="PCM_16")
    return path


def command(*args: str) -> list[str]:
    return [sys.executable, "-m", "dancejax", "live", "--model", str(MODEL), *args]


def test_osc_frames_arrive_in_order_none_missing(clip, tmp_path):
    from pythonosc.osc_message import OscMessage

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    got = []

    def receive():
        while True:
            try:
                got.append(OscMessage(sock.recvfrom(65536)[0]))
            except socket.timeout:
                if done.is_set():
                    return

    done = threading.Event()
    thread = threading.Thread(target=receive)
    thread.start()
    out = tmp_path / "rec.bvh"
    try:
        code = live.main(["--model", str(MODEL), "--audio", str(clip), "--fast", "--quiet",
                          "--genre", "salsa", "--osc", f"127.0.0.1:{sock.getsockname()[1]}",
                          "--bvh", str(out)])
    finally:
        done.set()
        thread.join()
    assert code == 0
    frames = [m for m in got if m.address == live_sinks.OSC_FRAME]
    names = [m for m in got if m.address == live_sinks.OSC_SKELETON]
    assert [m.params[0] for m in frames] == list(range(120))  # 4 s at 30 fps, in order
    assert names and names[0].params == list(checkpoint.Bundle.load(MODEL).skeleton.names)
    first = frames[10].params
    assert len(first) == 2 + 3 + 4 * 43 and abs(first[1] - 10 / 30) < 1e-6
    q = np.asarray(first[5:]).reshape(43, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
    # What OSC carried is what the BVH recorded.
    motion = bvh.read(out)
    assert motion.num_frames == 120
    _, rec = skeleton.motion_to_pose(motion)
    dots = np.abs(np.sum(rec[10] * q, -1))
    assert dots.min() > 1 - 1e-5


def wait_for(proc, pattern: str, timeout: float = 60.0) -> str:
    """The first stderr line of ``proc`` holding ``pattern`` (its other lines dropped)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stderr.readline()
        if pattern in line:
            return line
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"no {pattern!r} from the live command")


def test_ctrl_c_mid_stream_leaves_a_whole_bvh(tmp_path):
    out = tmp_path / "rec.bvh"
    proc = subprocess.Popen(command("--audio", str(SONG), "--bvh", str(out)),
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        wait_for(proc, "live:")  # the first status line: 2 s of dancing
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "stopped (Ctrl-C)" in err and "wrote" in err
    motion = bvh.read(out)  # reads back whole
    assert 45 <= motion.num_frames < 900 and motion.values.shape == (motion.num_frames, 132)
    assert f"({motion.num_frames} frames" in err
    left = sorted(p.name for p in tmp_path.iterdir() if p.name != "default-cache")
    assert left == ["rec.bvh"]  # no spool or part left


def test_stdin_pcm_dances_as_the_same_samples_from_a_file(clip, tmp_path):
    pcm = sf.read(clip, dtype="int16")[0].tobytes()
    from_stdin, from_file = tmp_path / "stdin.bvh", tmp_path / "file.bvh"
    r = subprocess.run(command("--stdin", "--rate", "44100", "--channels", "2", "--quiet",
                               "--genre", "salsa", "--bvh", str(from_stdin)),
                       input=pcm, capture_output=True, timeout=120)
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    assert live.main(["--model", str(MODEL), "--audio", str(clip), "--fast", "--quiet",
                      "--genre", "salsa", "--bvh", str(from_file)]) == 0
    assert from_stdin.read_bytes() == from_file.read_bytes()


def test_a_compact_model_dances_live(tiny_compact_run, tmp_path, capsys):
    """A model on compact features dances live, on the causal beats (dancejax.dancing.dancer)."""
    song = tiny_compact_run.corpus / "salsa" / "music" / "song1.wav"  # 5 s
    out = tmp_path / "x.bvh"
    assert live.main(["--model", str(tiny_compact_run.workdir), "--audio", str(song),
                      "--fast", "--bvh", str(out)]) == 0
    err = capsys.readouterr().err
    assert "error" not in err and "wrote" in err
    motion = bvh.read(out)
    assert motion.num_frames == 150 and np.isfinite(motion.values).all()
    assert np.abs(np.diff(motion.values[:, 3:], axis=0)).max() > 0  # it moves


class FakeSounddevice:
    """A stand-in for ``sounddevice`` (no sound card here): its input stream plays the
    clip's samples into the callback from a thread at the music's pace, as a sound card
    does, then presses Ctrl-C (again every 2 s until the stream is closed: a Ctrl-C that
    lands inside a compiled call can be lost, and the test must not hang on it)."""

    def __init__(self, y: np.ndarray, sr: int):
        self.y, self.sr, self.opened, self.closed = y, sr, [], False

    def query_devices(self, device, kind):
        assert kind == "input"
        return {"default_samplerate": float(self.sr)}

    def InputStream(self, *, device, channels, samplerate, blocksize, dtype,
                    callback):  # noqa: N802
        fake = self

        class Stream:
            def __enter__(self):
                fake.opened.append((device, channels, samplerate, blocksize, dtype))

                def play():
                    start = time.monotonic()
                    for i in range(0, len(fake.y), blocksize):
                        callback(fake.y[i:i + blocksize, None], blocksize, None, None)
                        time.sleep(max(start + (i + blocksize) / samplerate
                                       - time.monotonic(), 0.0))
                    time.sleep(1.0)  # let the dancer take the last blocks
                    while not fake.closed:
                        signal.raise_signal(signal.SIGINT)
                        time.sleep(2.0)
                threading.Thread(target=play, daemon=True).start()
                return self

            def __exit__(self, *exc):
                fake.closed = True
                return False
        return Stream()


def test_a_sound_device_through_sounddevice(clip, tmp_path, monkeypatch):
    y, sr = sf.read(clip, dtype="float32")
    mono = y.mean(axis=1).astype(np.float32)
    fake = FakeSounddevice(mono, sr)
    monkeypatch.setitem(sys.modules, "sounddevice", fake)
    out = tmp_path / "mic.bvh"
    assert live.main(["--model", str(MODEL), "--input", "default", "--quiet", "--genre",
                      "salsa", "--bvh", str(out)]) == 0
    assert fake.opened == [(None, 1, sr, sr // 100, "float32")]  # 10-ms blocks
    d = dancer.Dancer.load(MODEL, genre="salsa")
    want = np.concatenate([d.feed(mono[i:i + 441], sr).values
                           for i in range(0, len(mono), 441)])
    motion = bvh.read(out)
    assert motion.num_frames == len(want)  # every block heard; Ctrl-C before the flush
    np.testing.assert_allclose(motion.values, want, atol=1e-3)


def test_bad_flags_are_one_line_and_write_nothing(clip, tmp_path, capsys):
    existing = tmp_path / "dance.bvh"
    existing.write_text("mine")
    for args, words in (
            (["--audio", str(clip), "--bvh", str(existing)], ["exists", "--overwrite"]),
            (["--stdin"], ["--rate"]),
            (["--audio", str(clip), "--osc", "nohost"], ["HOST:PORT"]),
            (["--audio", str(tmp_path / "missing.ogg")], ["missing.ogg"]),
            (["--audio", str(clip), "--bvh", str(tmp_path / "d.glb")], ["d.glb"]),
            (["--audio", str(clip), "--genre", "tango", "--bvh", str(tmp_path / "x.bvh")],
             ["tango"])):
        assert live.main(["--model", str(MODEL), *args]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
        assert all(w in err for w in words), err
    assert existing.read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "default-cache") == [
        "dance.bvh"]


def test_the_live_page_is_the_player_with_a_websocket():
    skel = checkpoint.Bundle.load(MODEL).skeleton
    rest = np.tile(np.array([1.0, 0, 0, 0], np.float32), (1, skel.num_joints, 1))
    motion = skeleton.pose_to_motion(skel, np.zeros((1, 3)), rest, 1 / 30)
    html = page.page_html(motion, live="/ws")
    meta = json.loads(html.split('id="dance-meta">')[1].split("</script>")[0])
    assert meta["live"] == "/ws" and "new WebSocket" in html
    with pytest.raises(ValueError, match="path"):
        page.page_html(motion, live="ws")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install "
                                             "chromium): the browser test cannot run")
def test_chromium_draws_the_frames_as_they_arrive(tmp_path):
    proc = subprocess.Popen(command("--audio", str(SONG), "--serve", "0", "--genre", "salsa"),
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        url = wait_for(proc, "live page:").split("live page:")[1].strip()
        shot = tmp_path / "shot.png"
        cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader", "--disable-gpu-sandbox", "--no-first-run",
               "--disable-background-networking", "--disable-component-update",
               "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}",
               "--window-size=960,540", "--virtual-time-budget=4000", "--dump-dom",
               f"--screenshot={shot}", url]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    assert r.returncode == 0 and shot.exists(), r.stderr[-2000:]
    attrs = body_attributes(r.stdout)
    assert attrs["data-state"] == "live", attrs
    assert int(attrs["data-received"]) >= 5 and int(attrs["data-frame"]) >= 5
    from PIL import Image

    with Image.open(shot) as im:
        limbs = figure_pixels(np.asarray(im.convert("RGB"), np.int16))
    assert limbs.sum() > 2000  # a figure, not a blank page
    ys, xs = np.nonzero(limbs)
    assert 200 < xs.mean() < 760 and 60 < ys.mean() < 480


def test_python_m_dancejax_live_help_names_the_outputs():
    r = subprocess.run([sys.executable, "-m", "dancejax", "live", "--help"], capture_output=True,
                       text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 0
    assert all(flag in r.stdout for flag in ("--osc", "--serve", "--bvh", "--stdin", "--input"))
