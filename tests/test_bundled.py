"""The bundled model (`dancejax/models/default`, package data) and the example songs that
the README's first command uses: they load (with no path, from any folder), agree with the
`default` preset they are documented as, and dance.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from dancejax.core import config as config_lib
from dancejax.motion import bvh, quat
from dancejax.audio import music_features
from dancejax.nn import checkpoint
from dancejax.dancing import generate, post

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "dancejax" / "models" / "default"
SONG = REPO / "examples" / "samba_isobel_30s.ogg"
FRAMES = 90  # 3 s: enough to see the genre input act, quick on a CPU


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    if not MODEL.is_dir():
        pytest.fail(f"{MODEL}: the bundled model is missing")
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    here = os.getcwd()
    os.chdir(elsewhere)  # no path, and a working folder with no models/ in it
    try:
        bundle = checkpoint.Bundle.load()
    finally:
        os.chdir(here)
    assert checkpoint.bundled_model() == MODEL and bundle.path == MODEL
    return bundle


@pytest.fixture(scope="module")
def feats(loaded):
    """What the bundled model hears of the example song (its own kind of features)."""
    return music_features.features(SONG, fps=30.0, kind=loaded.config.audio_features)[:FRAMES]


def test_bundled_model_is_the_default_preset(loaded):
    """MODEL.md says the bundled model is the `default` preset trained on `data/`: every
    config key but the corpus-derived and bookkeeping ones must agree, or the preset changed
    without retraining (or the other way round)."""
    want = config_lib.to_dict(config_lib.get_config("default"))
    got = config_lib.to_dict(loaded.config)
    derived = {"num_joints", "num_genres", "audio_dim", "save_every", "export_every"}
    diff = {k: (got[k], want[k]) for k in want if k not in derived and got[k] != want[k]}
    assert diff == {}
    assert loaded.genres == ("indian", "salsa")
    assert loaded.skeleton.num_joints == 43


def test_bundled_model_dances_to_the_example_song(loaded, feats, tmp_path):
    salsa = generate.genre_id(loaded, "salsa")
    (poses,) = generate.generate_poses(loaded, [feats], genre_ids=[salsa])
    assert poses.shape == (FRAMES, 43, 4)
    assert np.all(np.isfinite(poses))
    np.testing.assert_allclose(np.linalg.norm(poses, axis=-1), 1.0, atol=1e-3)
    # it moves: the mean joint turn per frame is well above float noise
    step = np.asarray(quat.geodesic_angle(poses[1:], poses[:-1]))
    assert float(step.mean()) > 1e-3
    motion = post.to_motion(loaded.skeleton, loaded.stats, loaded.fps, poses)
    out = tmp_path / "dance.bvh"
    bvh.write(motion, out)
    again = bvh.read(out)
    assert again.num_frames == FRAMES and again.num_joints == 43


def test_bundled_model_genre_input_changes_the_dance(loaded, feats):
    """Where the bundled model has a genre embedding, `--genre` must change the dance (not
    only its first pose): the two genres' dances differ beyond their seed poses."""
    if not loaded.has_genre_embedding:
        pytest.skip("the bundled model has no genre input")
    ids = [generate.genre_id(loaded, g) for g in ("indian", "salsa")]
    a, b = generate.generate_poses(loaded, [feats, feats], genre_ids=ids)
    late = slice(FRAMES // 2, None)
    angle = np.asarray(quat.geodesic_angle(a[late], b[late]))
    assert float(np.degrees(angle).mean()) > 2.0


@pytest.mark.parametrize("song, genre", [
    ("salsa/music/kmacleod_Samba_Isobel.ogg", "salsa"),
    ("indian/music/0ad_Land_between_the_two_Seas.ogg", "indian")])
def test_bundled_model_hears_the_validation_songs(loaded, song, genre):
    """The bundled model carries its music-genre recognizer (so `sample.py` without
    `--genre` dances the song's genre), and it places both validation songs, which it was
    not fitted on, in their genres above the unsure threshold."""
    assert loaded.recognizer is not None
    path = REPO / "data" / song
    if not path.is_file():
        pytest.fail(f"{path}: the bundled corpus is missing")
    heard = loaded.recognizer.hear(path)
    assert heard.genre == genre and heard.confident
