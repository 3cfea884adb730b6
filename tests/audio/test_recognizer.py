"""dancejax.audio.recognizer: hear a song's genre, save it as JSON, measure it leave-one-song-out.

The songs are synthetic: "fast" songs (clicks at 150-170 BPM over a high tone) and "slow"
ones (70-85 BPM over a low tone), as different as two genres can be, so that any working
recognizer tells them apart; real-corpus figures are in MODEL.md.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import make_genre_song
from dancejax.audio import recognizer


@pytest.fixture(scope="module")
def songs(tmp_path_factory):
    root = tmp_path_factory.mktemp("songs")
    return {g: [make_genre_song(root / f"{g}{i}.wav", 12.0 + 2 * i, fast=g == "fast",
                                seed=10 * (g == "fast") + i) for i in range(3)]
            for g in ("fast", "slow")}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def fitted(songs, cache):
    return recognizer.fit(songs, ("fast", "slow"), augment=1, cache_dir=cache)


def test_window_features_shape(songs, tmp_path):
    from dancejax.audio import decode

    y = decode.load(songs["fast"][2])  # 16 s: windows at 0 and 5 s
    x = recognizer.window_features(y)
    assert x.shape == (2, recognizer.FEATURE_DIM) and np.all(np.isfinite(x))
    short = make_genre_song(tmp_path / "short.wav", 4.0, fast=False, seed=1)
    assert recognizer.window_features(decode.load(short)).shape == (1, recognizer.FEATURE_DIM)


def test_hears_the_genre_of_an_unheard_song(fitted, tmp_path):
    assert fitted.genres == ("fast", "slow") and fitted.info["songs"] == 6
    for g, fast in (("fast", True), ("slow", False)):
        heard = fitted.hear(make_genre_song(tmp_path / f"new_{g}.wav", 11.0, fast=fast,
                                            seed=99))
        assert heard.genre == g and heard.confident, heard
        assert sum(heard.probabilities.values()) == pytest.approx(1.0)


def test_json_round_trip_is_exact(fitted, songs):
    from dancejax.audio import decode

    again = recognizer.Recognizer.from_dict(json.loads(json.dumps(fitted.to_dict())))
    y = decode.load(songs["slow"][0])
    np.testing.assert_array_equal(again.window_probabilities(y),
                                  fitted.window_probabilities(y))
    assert again.info == fitted.info


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.pop("classifier"), "keys"),
    (lambda d: d.update(feature_version=0), "version"),
    (lambda d: d["classifier"].update(weights=[[0.0, 1.0]]), "shapes|weights"),
    (lambda d: d["classifier"].update(std=[-1.0] * recognizer.FEATURE_DIM), "finite"),
    (lambda d: d.update(genres="fast"), "genres"),
])
def test_from_dict_rejects(fitted, mutate, match):
    raw = json.loads(json.dumps(fitted.to_dict()))
    mutate(raw)
    with pytest.raises(ValueError, match=match):
        recognizer.Recognizer.from_dict(raw)


def test_leave_one_song_out(songs, cache):
    res = recognizer.leave_one_song_out(songs, ("fast", "slow"), augment=1, cache_dir=cache)
    assert res["songs"] == 6 and set(res["per_genre"]) == {"fast", "slow"}
    assert res["windows"] == {"fast": 4, "slow": 4}  # 12, 14 and 16 s: 1, 1 and 2 windows
    assert min(res["per_genre"].values()) >= 0.9


def test_augmented_copies_are_seeded_and_cached(songs, tmp_path):
    path = songs["fast"][0]
    first = recognizer.song_windows(path, 2, cache_dir=tmp_path)
    assert len(first) == 3 and len(list(tmp_path.glob("genre-*.npz"))) == 3
    assert not np.allclose(first[0], first[1]) and not np.allclose(first[1], first[2])
    again = recognizer.song_windows(path, 2, cache_dir=None)  # computed anew: the same
    for a, b in zip(first, again):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
    for entry in tmp_path.glob("genre-*.npz"):
        entry.write_bytes(b"damaged")
    for a, b in zip(first, recognizer.song_windows(path, 2, cache_dir=tmp_path)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
