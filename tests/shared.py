"""What several test files share: a tiny exported model and random song features (the
dance tests' models and songs are fixtures in conftest.py), the cell and unroll tests'
tiny models and data (fixtures, imported by those tests), a skeleton with degenerate
joints, the start of a Blender glTF script, and the helpers that read a browser's
screenshot of the player page."""

from __future__ import annotations

import importlib.util
import math
import re
import shutil
from fractions import Fraction
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import soundfile as sf
from flax import nnx

from dancejax.core.config import get_config
from dancejax.motion import bvh, skeleton
from dancejax.audio import stft
from dancejax.nn import cell, stats as stats_lib
from dancejax.nn.cell import DanceModel
from dancejax.nn.checkpoint import Bundle

from conftest import make_bvh_text

GENRES = ("indian", "salsa")


def tiny_skeleton() -> tuple[skeleton.Skeleton, np.ndarray, np.ndarray]:
    """The conftest corpus skeleton (4 joints, CRLF, ZYX root, ZXY others), a root
    position and a pose to seed from."""
    motion = bvh.parse(make_bvh_text(8, seed=3))
    root, quats = skeleton.motion_to_pose(motion)
    return skeleton.Skeleton.from_motion(motion), root[1], quats[1]


def make_bundle(skel, config, seed_pose, root_mean, genres=GENRES, params=None) -> Bundle:
    a = config.audio_dim
    stats = stats_lib.Stats(audio_mean=np.full(a, 1.0, np.float32),
                       audio_std=np.full(a, 2.0, np.float32),
                       root_mean=np.asarray(root_mean, np.float32),
                       root_std=np.ones(3, np.float32),
                       seed_poses=np.stack([seed_pose] * len(genres)).astype(np.float32))
    return Bundle(config=config, skeleton=skel, stats=stats, genres=tuple(genres),
                  info={"note": "test"}, params=params)


def export_random_model(path: Path, skel, seed_pose, root_mean, *, init_seed: int = 0,
                        params_config=None, genres=GENRES, **overrides) -> Path:
    """An exported tiny model of ``skel`` with random parameters (of ``params_config``, to
    make a checkpoint whose arrays disagree with its meta)."""
    config = get_config("tiny", num_joints=skel.num_joints, num_genres=len(genres),
                        audio_dim=stft.FEATURE_DIM, **overrides)
    _, params = cell.init(params_config or config, jax.random.key(init_seed))
    return make_bundle(skel, config, seed_pose, root_mean, genres, params).save(path)


# A joint with a zero-length bone (Toe sits on Foot) and a joint with neither children
# nor an End Site (Prop).
DEGENERATE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftFoot
  {
    OFFSET 10 -80 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftToe
    {
      OFFSET 0 0 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 0 0
      }
    }
  }
  JOINT Prop
  {
    OFFSET 0 20 5
    CHANNELS 3 Zrotation Xrotation Yrotation
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
5 1 -2 10 20 30 -15 0 5 40 0 0 0 90 0
10 2 -4 20 40 60 -30 0 10 80 0 0 0 180 0
"""


# What every Blender glTF import script starts with (tests/formats/test_gltf.py's and
# tests/motion/test_retarget.py's).
BLENDER_GLTF_PREAMBLE = r'''
import json, sys
try:
    import numpy
except ImportError:
    print("DANCEJAX-NO-NUMPY")
    sys.exit(0)
numpy.bool = bool  # Blender 3.4's glTF importer uses numpy.bool (gone from numpy 1.24)
import bpy
'''


CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(n)), None)


def body_attributes(dom: str) -> dict:
    """The ``data-*`` attributes of the dumped DOM's <body> (the player's test hooks)."""
    return dict(re.findall(r'(data-[a-z]+)="([^"]*)"', re.search(r"<body([^>]*)>", dom).group(1)))


def figure_pixels(rgb: np.ndarray) -> np.ndarray:
    """Where the red (left) or blue (right) limbs are: strongly coloured pixels (the sky,
    the floor and the bar are greys)."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return ((r - b > 60) & (r - g > 60)) | ((b - r > 60) & (b - g > 20))


def sample_main():
    """``sample.py``'s ``main``, loaded from the checkout's script."""
    spec = importlib.util.spec_from_file_location("sample_script",
                                                  Path(__file__).resolve().parents[1] /
                                                  "sample.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def expected_frames(path: Path, fps: int = 30) -> int:
    """floor(duration * fps) in exact arithmetic (3.3 * 30 is 98.99999... in floats)."""
    info = sf.info(str(path))
    return math.floor(Fraction(info.frames, info.samplerate) * fps)


def random_features(rng, frames: int) -> np.ndarray:
    return rng.gamma(1.0, 3.0, size=(frames, stft.FEATURE_DIM)).astype(np.float16)


J, A, B, T = 5, 24, 2, 8


def tiny(**overrides):
    return get_config("tiny", num_joints=J, audio_dim=A, **overrides)


def unit(x):
    return x / jnp.linalg.norm(x, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def data():
    ka, ks, kt = jax.random.split(jax.random.key(42), 3)
    audio = jax.random.normal(ka, (B, T, A))
    seed = unit(jax.random.normal(ks, (B, J, 4)))
    target = unit(jax.random.normal(kt, (B, T, J, 4)))
    return audio, seed, target


@pytest.fixture(scope="module")
def model():  # no dropout, so that feeding alone decides the outputs
    return DanceModel(tiny(dropout=0.0), rngs=nnx.Rngs(0))


@pytest.fixture(scope="module")
def dropout_model():
    return DanceModel(tiny(dropout=0.5), rngs=nnx.Rngs(1))


@pytest.fixture(scope="module")
def genre_model():
    return DanceModel(tiny(genre_embedding=3, num_genres=2), rngs=nnx.Rngs(2))


def manual_unroll(m, audio, seed, target=None, mask=None, genre_emb=None):
    """Python loop over DanceModel.step: the reference for the scan."""
    emb, carry, prev, out = m.encode(audio), m.init_carry(audio.shape[0]), seed, []
    for t in range(audio.shape[1]):
        fed = prev
        if mask is not None and t > 0:
            fed = jnp.where(mask[t][:, None, None], target[:, t - 1], prev)
        carry, prev, _ = m.step(carry, emb[:, t], fed, genre_emb)
        out.append(prev)
    return jnp.stack(out, axis=1)


def assert_unit(q):
    np.testing.assert_allclose(jnp.linalg.norm(q, axis=-1), 1.0, atol=1e-5)


def loop_poses(m, audio, seed, **kwargs) -> np.ndarray:
    """:func:`dancejax.dancing.generate.generate` (the generation loop) of a model object, as
    one ``(B, T, J, 4)`` array."""
    from dancejax.dancing import generate

    return np.stack([d.poses for d in generate.generate(*cell.split(m), audio, seed,
                                                         **kwargs)])


@pytest.fixture
def cfg():
    return get_config("tiny")
