"""The figure shared by the glTF body, the page and the video: bones, sides, sizes, floor,
facing and the camera's leash."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dancejax.motion import bvh, skeleton
from dancejax.formats import figure
from shared import DEGENERATE

DATA = Path(__file__).parents[1] / "data"
CORPUS_CLIP = Path(__file__).resolve().parents[2] / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"


@pytest.fixture(scope="module")
def cmu() -> skeleton.Skeleton:
    if not CORPUS_CLIP.exists():
        pytest.skip("the bundled corpus (data/salsa) is not here")
    return skeleton.Skeleton.from_motion(bvh.read(CORPUS_CLIP))


@pytest.mark.parametrize("name, want", [
    ("lForeArm", "left"), ("LeftArm", "left"), ("mixamorig:LeftHand", "left"),
    ("l_knee", "left"), ("thigh_l", "left"), ("Arm.L", "left"), ("leftEye", "left"),
    ("rShldr", "right"), ("RightUpLeg", "right"), ("mixamorig:RightFoot", "right"),
    ("calf_r", "right"), ("hip", "centre"), ("lowerback", "centre"), ("Head", "centre"),
    ("root", "centre"), ("l", "centre"), ("rl", "centre")])
def test_side(name, want):
    assert figure.side(name) == want


def test_cmu_bones(cmu):
    fig = figure.make(cmu)
    assert figure.make(cmu) is fig  # cached
    offsets = np.asarray(cmu.offsets)
    # Every parent -> child bone and every End Site bone (none has zero length here).
    assert len(fig.start) == (cmu.num_joints - 1) + len(cmu.end_sites)
    for b in range(len(fig.start)):
        assert fig.owner[b] == fig.start[b] < cmu.num_joints
        if fig.end[b] < cmu.num_joints:
            np.testing.assert_allclose(fig.local_end[b], offsets[fig.end[b]])
            assert cmu.parents[fig.end[b]] == fig.start[b]
    arm = cmu.names.index("lForeArm")
    assert fig.sides[list(fig.end).index(arm)] == "left"
    assert 140 < fig.height < 200  # a person, in centimetres
    assert np.all(fig.radius >= 0.008 * fig.height) and np.all(fig.radius <= 0.03 * fig.height)
    assert np.all(fig.joint_radius > 0)


def test_degenerate_bones_and_markers():
    skel = skeleton.Skeleton.from_motion(bvh.parse(DEGENERATE))
    fig = figure.make(skel)
    names = list(skel.names)
    pairs = {(names[s], names[e]) for s, e in zip(fig.start, fig.end)}
    assert pairs == {("Hips", "LeftFoot"), ("Hips", "Prop")}  # Foot->Toe and Toe's site: 0
    assert fig.joint_radius[names.index("LeftToe")] == pytest.approx(0.02 * fig.height)
    assert np.all(np.isfinite(fig.radius)) and np.all(fig.joint_radius > 0)


def test_height_of_flat_and_point_skeletons():
    point = skeleton.Skeleton(names=("a",), parents=(-1,), offsets=((0.0, 0.0, 0.0),),
                              channels=(("Xrotation",),))
    assert figure.skeleton_height(point) == 1.0
    fig = figure.make(point)
    assert len(fig.start) == 0 and fig.joint_radius[0] == pytest.approx(0.02)
    flat = skeleton.Skeleton(names=("a", "b"), parents=(-1, 0),
                             offsets=((0.0, 0.0, 0.0), (3.0, 0.0, 0.0)),
                             channels=(("Xrotation",), ("Xrotation",)))
    assert figure.skeleton_height(flat) == 3.0


def test_points_are_joints_then_end_sites():
    motion = bvh.read(DATA / "two_roots.bvh")
    skel = skeleton.Skeleton.from_motion(motion)
    root, quats = skeleton.motion_to_pose(motion)
    pts = skeleton.points(skel, root, quats)
    assert pts.shape == (2, skel.num_joints + len(skel.end_sites), 3)
    np.testing.assert_allclose(pts[:, :skel.num_joints], skeleton.motion_positions(motion),
                               atol=1e-6)
    for s, (j, offset) in enumerate(skel.end_sites):  # each End Site rides on its joint
        gap = np.linalg.norm(pts[:, skel.num_joints + s] - pts[:, j], axis=-1)
        np.testing.assert_allclose(gap, np.linalg.norm(offset), atol=1e-6)
    np.testing.assert_allclose(pts[0], figure.rest_points(skel), atol=1e-6)  # frame 0: zeros
    with pytest.raises(ValueError, match="quats"):
        skeleton.points(skel, root, quats[:, :1])


def test_floor_is_under_every_capsule():
    motion = bvh.parse(DEGENERATE)
    skel = skeleton.Skeleton.from_motion(motion)
    fig = figure.make(skel)
    pts = skeleton.points(skel, *skeleton.motion_to_pose(motion))
    floor = figure.floor_height(fig, pts)
    assert floor <= pts[..., 1].min() - fig.radius.min() + 1e-6
    assert floor > pts[..., 1].min() - 2 * fig.joint_radius.max()


def test_facing(cmu):
    num = cmu.num_joints
    rest = figure.rest_points(cmu)
    np.testing.assert_allclose(figure.facing(figure.make(cmu), rest), [0.0, 1.0], atol=1e-9)
    turned = rest @ np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])  # +90 degrees about Y
    np.testing.assert_allclose(turned[num - 1], [rest[num - 1, 2], rest[num - 1, 1],
                                                 -rest[num - 1, 0]])
    np.testing.assert_allclose(figure.facing(figure.make(cmu), turned), [1.0, 0.0], atol=1e-9)
    no_sides = skeleton.Skeleton(names=("a", "b"), parents=(-1, 0),
                                 offsets=((0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
                                 channels=(("Xrotation",), ("Xrotation",)))
    fig = figure.make(no_sides)
    assert list(figure.facing(fig, figure.rest_points(no_sides))) == [0.0, 1.0]


def test_follow_is_a_causal_leash():
    t = np.linspace(0, 1, 200)
    xz = np.stack([np.where(t < 0.3, 0.1 * np.sin(40 * t), 5 * (t - 0.3)), 0 * t], 1)
    target = figure.follow(xz, 0.5)
    assert np.all(target[:60] == xz[0])  # within the leash: the camera stays put
    gap = np.linalg.norm(xz - target, axis=1)
    assert gap.max() <= 0.5 + 1e-9 and gap[-1] == pytest.approx(0.5)
    np.testing.assert_array_equal(figure.follow(xz[:120], 0.5), target[:120])  # causal
    with pytest.raises(ValueError, match="expected"):
        figure.follow(xz[:, :1], 0.5)
    assert figure.camera_distance(170.0, 60.0) > 170.0
