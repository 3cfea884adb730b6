"""Writes the bad-input corpus next to this script: python tests/data/bad/make_bad.py.

Each file is small and has one defect; its name says which. Two are valid but awkward:
``silent.wav`` (a song with no sound) and ``other_skeleton.bvh`` (a clip of another
skeleton). What each must produce is listed in ``tests/test_bad_input.py``. The files are
committed; this script documents how they were made and rewrites them byte for byte
(seeded randomness, no timestamps).
"""

from __future__ import annotations

import io
import wave
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

GOOD_BVH = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0
1 90 0 10 0 0 5 0 0
2 90 0 20 0 0 10 0 0
"""


def _bvh_files() -> dict[str, bytes]:
    lines = GOOD_BVH.splitlines(keepends=True)
    header, frames = "".join(lines[:18]), lines[18:]
    hier_only = "".join(lines[:15])
    return {
        "truncated.bvh": GOOD_BVH[:GOOD_BVH.index("JOINT Spine") + 20].encode(),
        "short_line.bvh": (header + frames[0] + "1 90 0 10 0 0 5 0\n" + frames[2]).encode(),
        "nan_value.bvh": (header + frames[0] + "1 90 0 nan 0 0 5 0 0\n" + frames[2]).encode(),
        "inf_value.bvh": (header + frames[0] + frames[1] + "2 90 0 20 0 0 inf 0 0\n").encode(),
        "junk_number.bvh": (header + "0 90 0 1.0abc 0 0 0 0 0\n" + "".join(frames[1:])).encode(),
        "zero_frames.bvh": (hier_only + "MOTION\nFrames: 0\nFrame Time: 0.0333333\n").encode(),
        "no_hierarchy.bvh": GOOD_BVH[len("HIERARCHY\n"):].encode(),
        "no_motion.bvh": hier_only.encode(),
        "unbalanced_braces.bvh": GOOD_BVH.replace("\t\t}\n\t}\n}\n", "\t\t}\n\t}\n", 1).encode(),
        "frames_overcount.bvh": GOOD_BVH.replace("Frames: 3", "Frames: 1000000").encode(),
        "empty.bvh": b"",
        "random_bytes.bvh": np.random.default_rng(1).bytes(512),
        # Another skeleton: same shape, other joint names (for resuming on another corpus).
        "other_skeleton.bvh": GOOD_BVH.replace("Hips", "Pelvis").replace("Spine", "Chest")
        .encode(),
    }


def _wav(samples: np.ndarray, sr: int = 16000) -> bytes:
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(sr)
        w.writeframes(np.asarray(samples, "<i2").tobytes())
    return buf.getvalue()


def _audio_files() -> dict[str, bytes]:
    tone = (8000 * np.sin(2 * np.pi * 440 * np.arange(4000) / 16000)).astype("<i2")
    return {
        "empty.wav": b"",  # 0 bytes
        "zero_samples.wav": _wav(np.zeros(0)),  # a valid header, no samples
        "silent.wav": _wav(np.zeros(8000), sr=8000),  # 1 s of silence: usable, with a warning
        "text.mp3": b"this is not an mp3, it is text\n" * 20,
        "ten_samples.wav": _wav(tone[:10]),  # shorter than one motion frame
        "truncated.wav": _wav(tone)[:30],  # cut inside the header
        "fake.m4a": b"\x00\x00\x00\x18ftypM4A \x00\x00\x02\x00isomiso2" + bytes(200),
        "fake.aac": b"\xff\xf1\x50\x80" + bytes(300),  # an ADTS sync word, then nothing
    }


def files() -> dict[str, bytes]:
    """Every bad file: name -> bytes."""
    return {**_bvh_files(), **_audio_files()}


def main(folder: Path = HERE) -> None:
    for name, data in files().items():
        (folder / name).write_bytes(data)


if __name__ == "__main__":
    main()
