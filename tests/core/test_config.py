"""The one Config (dancejax.core.config): presets, the JSON round trip, what loading
refuses (one line naming the source), and the keys added after the first release."""

from __future__ import annotations

import json

import pytest

from dancejax.core import config as config_lib
from dancejax.core.config import ADDED_KEYS, PRESETS, Config, ConfigError, get_config


def test_presets_are_named_configs():
    assert PRESETS == ("thesis", "default", "tiny")
    thesis = get_config("thesis")
    assert (thesis.encoder_sizes, thesis.lstm_a_size, thesis.lstm_b_size) == (
        (1200, 600, 172), 500, 500)
    assert get_config("tiny").preset == "tiny" and get_config().preset == "default"
    assert get_config("tiny", seed=3).seed == 3  # overrides win
    with pytest.raises(ConfigError, match="unknown preset 'huge'; choose one of thesis"):
        get_config("huge")


@pytest.mark.parametrize("preset", PRESETS)
def test_json_round_trip_is_exact(preset, tmp_path):
    config = get_config(preset, genres=("salsa",), lr=3e-4)
    assert config_lib.loads(config_lib.dumps(config)) == config
    path = tmp_path / "config.json"
    path.write_text(config_lib.dumps(config), "utf-8")
    assert config_lib.read(path) == config
    assert isinstance(config_lib.read(path).encoder_sizes, tuple)


def test_replace_validates():
    config = get_config("tiny")
    assert config.replace(lr=1e-2).lr == 1e-2 and config.lr != 1e-2
    with pytest.raises(ConfigError, match="'teacher_forcing': 2.0 is not in"):
        config.replace(teacher_forcing=2.0)


@pytest.mark.parametrize("change, match", [
    (lambda d: d.update(colour="red"), "unknown config key\\(s\\): colour"),
    (lambda d: d.pop("lr"), "missing config key\\(s\\): lr"),
    (lambda d: d.update(epochs=True), "'epochs': expected int, got True"),
    (lambda d: d.update(lr="fast"), "'lr': expected a number"),
    (lambda d: d.update(lr=float("nan")), "'lr': expected a finite number"),
    (lambda d: d.update(encoder_sizes=5), "'encoder_sizes': expected a list"),
    (lambda d: d.update(loss="hinge"), "'loss': 'hinge' is not one of"),
])
def test_loads_refuses_in_one_line_naming_the_source(change, match):
    data = json.loads(config_lib.dumps(get_config("tiny")))
    change(data)
    with pytest.raises(ConfigError, match=f"^runs/x/config.json: .*{match}") as e:
        config_lib.loads(json.dumps(data), "runs/x/config.json")
    assert "\n" not in str(e.value)


def test_read_errors_name_the_path(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        config_lib.read(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json", "utf-8")
    with pytest.raises(ConfigError, match=f"{bad}: not valid JSON"):
        config_lib.read(bad)
    with pytest.raises(ConfigError, match="must be a JSON object"):
        config_lib.loads("[1, 2]")


def test_a_config_saved_before_the_added_keys_loads_as_it_was_trained():
    data = config_lib.to_dict(get_config("tiny"))
    for key in ADDED_KEYS:
        del data[key]
    old = config_lib.from_dict(data)
    for key, value in ADDED_KEYS.items():
        assert getattr(old, key) == value, key
    assert set(ADDED_KEYS) < {f for f in Config.__dataclass_fields__}
