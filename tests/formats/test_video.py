"""The 3D video: an mp4 at 30 fps, 640x480, with the music, the figure in view even when
the dancer travels; one-line errors, and none of them after work has started."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import make_song
from dancejax.motion import bvh
from dancejax.formats import video

CORPUS_CLIP = Path(__file__).resolve().parents[2] / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"
needs_ffmpeg = pytest.mark.skipif(
    shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None,
    reason="ffmpeg is not installed (apt-get install ffmpeg): the mp4 video is not tested")


@pytest.fixture(scope="module")
def clip() -> bvh.Motion:
    if not CORPUS_CLIP.exists():
        pytest.skip("the bundled corpus (data/salsa) is not here")
    motion = bvh.read(CORPUS_CLIP)
    return dataclasses.replace(motion, values=motion.values[1:241])  # 2 s at 120 fps


def probe(path: Path) -> dict:
    r = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-show_streams", "-of",
                        "json", str(path)], capture_output=True, text=True, check=True)
    return {s["codec_type"]: s for s in json.loads(r.stdout)["streams"]}


def frame_at(path: Path, seconds: float, tmp_path: Path) -> np.ndarray:
    png = tmp_path / f"frame{seconds}.png"
    subprocess.run(["ffmpeg", "-loglevel", "error", "-y", "-ss", str(seconds), "-i", str(path),
                    "-frames:v", "1", str(png)], check=True)
    with Image.open(png) as im:
        return np.asarray(im.convert("RGB"), np.int16)


def limbs(rgb: np.ndarray) -> np.ndarray:
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return ((r - b > 60) & (r - g > 60)) | ((b - r > 60) & (b - g > 20))


@needs_ffmpeg
def test_mp4_with_music(clip, tmp_path):
    song = tmp_path / "song.wav"
    make_song(song, 3.0, seed=2)
    out = video.render_video(clip, tmp_path / "d.mp4", audio_path=song)
    streams = probe(out)
    v = streams["video"]
    assert v["codec_name"] == "h264" and (v["width"], v["height"]) == (640, 480)
    assert v["r_frame_rate"] == "30/1" and int(v["nb_read_frames"]) == 60
    assert "audio" in streams and float(streams["audio"]["duration"]) == pytest.approx(2.0, abs=0.1)
    first, later = frame_at(out, 0.0, tmp_path), frame_at(out, 1.5, tmp_path)
    assert limbs(first).sum() > 1500 and limbs(later).sum() > 1500  # the figure is drawn
    assert (np.abs(first - later).sum(-1) > 60).sum() > 500  # and it moves
    with pytest.raises(FileExistsError):
        video.render_video(clip, out)


@needs_ffmpeg
def test_the_camera_follows_a_travelling_dancer(clip, tmp_path):
    values = np.array(clip.values)
    values[:, 0] += np.linspace(0, 600, len(values))  # 6 m sideways in 2 s
    travelling = dataclasses.replace(clip, values=values)
    out = video.render_video(travelling, tmp_path / "t.mp4", width=320, height=240)
    assert (probe(out)["video"]["width"], probe(out)["video"]["height"]) == (320, 240)
    for seconds in (0.0, 1.9):
        ys, xs = np.nonzero(limbs(frame_at(out, seconds, tmp_path)))
        assert len(xs) > 300
        assert xs.min() > 2 and xs.max() < 317 and ys.min() > 2 and ys.max() < 237


def test_errors_come_before_any_work(clip, tmp_path, monkeypatch):
    with pytest.raises(video.VideoError, match=r"d\.avi: .*\.mp4"):
        video.render_video(clip, tmp_path / "d.avi")
    with pytest.raises(ValueError, match="width"):
        video.render_video(clip, tmp_path / "d.mp4", width=8)
    monkeypatch.setattr(video.shutil, "which", lambda name: None)
    assert not video.available()
    with pytest.raises(video.VideoError, match="ffmpeg is not installed") as e:
        video.render_video(clip, tmp_path / "d.mp4")
    assert "\n" not in str(e.value) and str(tmp_path / "d.mp4") in str(e.value)
    monkeypatch.undo()
    if video.available():
        with pytest.raises(video.VideoError, match="cannot read the song"):
            video.render_video(clip, tmp_path / "d.mp4", audio_path=tmp_path / "no.ogg")
    assert not list(tmp_path.iterdir())


def test_ffmpeg_dying_by_a_signal_is_one_line_naming_it(clip, tmp_path, monkeypatch):
    """A crashed ffmpeg (here one that kills itself with SIGSEGV) is never silent: one line
    naming the signal and what to do, and no half-written video."""
    fake = tmp_path / "bin" / "ffmpeg"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\nkill -SEGV $$\n")
    fake.chmod(0o755)
    monkeypatch.setattr(video.shutil, "which", lambda name: str(fake))
    with pytest.raises(OSError, match=r"ffmpeg died by SIGSEGV \(segmentation fault\); run"
                       ) as e:
        video.render_video(clip, tmp_path / "d.mp4", width=32, height=32)
    assert "\n" not in str(e.value) and str(tmp_path / "d.mp4") in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bin"]
