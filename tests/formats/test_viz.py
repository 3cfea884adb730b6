"""Dynamics plots and the stick-figure gif (the mp4 in 3D with music: test_video.py)."""

from __future__ import annotations


import numpy as np
import pytest
from PIL import Image

from conftest import make_bvh_text
from dancejax.motion import bvh, quat, skeleton
from dancejax.formats import viz


@pytest.fixture(scope="module")
def motion():
    return bvh.parse(make_bvh_text(61, seed=5, fps=30.0))


def test_angular_dynamics_of_a_steady_spin():
    t = np.arange(40) / 30
    angles = np.stack([90 * t, 0 * t, 0 * t], -1)  # 90 deg/s about Z
    q = np.asarray(quat.from_euler(angles, "ZXY"))[:, None]
    speed, accel, jerk = viz.angular_dynamics(q, 30.0)
    assert speed.shape == (39, 1) and accel.shape == (38, 1) and jerk.shape == (37, 1)
    np.testing.assert_allclose(speed, 90.0, rtol=1e-3)
    assert np.abs(accel).max() < 1.0 and np.abs(jerk).max() < 50.0
    with pytest.raises(ValueError, match="expected"):
        viz.angular_dynamics(q[:1], 30.0)


def test_find_joints():
    names = ["mixamorig:Hips", "Spine", "LeftForeArm", "lHand"]
    assert viz.find_joints(names, ["hip", "lForeArm"]) == [0, 2]
    assert viz.find_joints(names, ["spine", "lHand"]) == [1, 3]
    with pytest.raises(ValueError, match="no joint named 'tail'"):
        viz.find_joints(names, ["tail"])


def test_plot_dynamics_png(motion, tmp_path):
    out = viz.plot_dynamics(motion, tmp_path / "d.png")  # no hip/lForeArm: root + busiest
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(out) as im:
        assert im.size[0] > 400 and im.size[1] > 300
    chosen = viz.plot_dynamics(motion, tmp_path / "e.png", joints=["Spine", "LeftLeg"])
    assert chosen.stat().st_size > 10_000
    with pytest.raises(FileExistsError):
        viz.plot_dynamics(motion, out)
    with pytest.raises(ValueError, match="no joint named"):
        viz.plot_dynamics(motion, tmp_path / "f.png", joints=["lForeArm"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png", "e.png"]


def test_plot_prediction_png(tmp_path):
    t = np.arange(50) / 30
    angles = np.stack([90 * t, 20 * np.sin(3 * t), 0 * t], -1)
    real = np.stack([np.asarray(quat.from_euler(angles * k, "ZXY")) for k in (1, 2, 0)], 1)
    pred = real[::-1].copy()
    names = ["Hips", "Spine", "Head"]
    out = viz.plot_prediction(real, pred, names, 30.0, tmp_path / "p.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(out) as im:  # two columns: spine ("abdomen") and the busiest other
        assert im.size[0] > 900 and im.size[1] > 500
    one = viz.plot_prediction(real, pred[:30], names, 30.0, tmp_path / "q.png",
                              joints=["Spine"], every=1)
    with Image.open(one) as im:
        assert im.size[0] < 700
    with pytest.raises(FileExistsError):
        viz.plot_prediction(real, pred, names, 30.0, out)
    # a glitch of one frame (the CMU clips' starts) is cut off the axis, and said
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2)
    steady = np.random.default_rng(0).uniform(0, 100, 200)
    viz._cut_outliers(a, np.r_[2500.0, steady])
    viz._cut_outliers(b, steady)
    assert a.get_ylim() == (0, pytest.approx(1.2 * np.percentile(np.r_[2500.0, steady], 99)))
    assert [t.get_text() for t in a.texts] == ["off scale: 1 point(s), max 2,500"]
    assert not b.texts and b.get_ylim()[1] < 110
    plt.close(fig)
    with pytest.raises(ValueError, match="at least 4 frames"):
        viz.plot_prediction(real[:3], pred, names, 30.0, tmp_path / "r.png")
    with pytest.raises(ValueError, match="no joint named 'tail'"):
        viz.plot_prediction(real, pred, names, 30.0, tmp_path / "r.png", joints=["tail"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.png", "q.png"]


def test_render_gif(motion, tmp_path):
    skel = skeleton.Skeleton.from_motion(motion)
    positions = skeleton.motion_positions(motion)
    out = viz.render_video(skel, positions, tmp_path / "d.gif", 30.0, size=96, max_frames=40)
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 40 // 3 + 1  # ~10 fps
        assert im.size == (96, 96)
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("L"), np.int16))
    assert np.abs(frames[0] - frames[-1]).max() > 0  # it moves
    with pytest.raises(ValueError, match="must end in .gif"):
        viz.render_video(skel, positions, tmp_path / "d.mp4", 30.0)
    with pytest.raises(FileExistsError):
        viz.render_video(skel, positions, out, 30.0)


