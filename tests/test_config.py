"""The layered, typed config: precedence, type conversion, errors that name the key, TOML output."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from pipelines import config
from pipelines.config import Config, ConfigError, load_config, to_toml


def write_toml(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------- layers


def test_paper_preset_is_the_code_defaults():
    assert load_config() == Config()
    assert load_config("paper").datagen.scenes == 12_500


def test_preset_sets_its_values_and_keeps_other_defaults():
    cfg = load_config("smoke")
    assert cfg.datagen.scenes == 20
    assert cfg.datagen.image_size == 256
    assert cfg.objects.coacd_threshold == 0.1
    # A key the preset does not name keeps the dataclass default.
    assert cfg.datagen.camera_fov_deg == Config().datagen.camera_fov_deg


def test_file_wins_over_preset_and_set_wins_over_file(tmp_path):
    f = write_toml(tmp_path / "a.toml", "[datagen]\nscenes = 7\n")
    assert load_config("smoke", files=[f]).datagen.scenes == 7
    cfg = load_config("smoke", files=[f], overrides=["datagen.scenes=9"])
    assert cfg.datagen.scenes == 9
    # The file changes one key of the section; the preset's other keys stay.
    assert cfg.datagen.image_size == 256


def test_later_files_win_over_earlier_ones(tmp_path):
    a = write_toml(tmp_path / "a.toml", "seed = 1\n[datagen]\nscenes = 7\n")
    b = write_toml(tmp_path / "b.toml", "[datagen]\nscenes = 8\n")
    cfg = load_config("smoke", files=[a, b])
    assert (cfg.seed, cfg.datagen.scenes) == (1, 8)
    assert load_config("smoke", files=[b, a]).datagen.scenes == 7


def test_later_overrides_win():
    assert load_config(overrides=["seed=1", "seed=2"]).seed == 2


# --------------------------------------------------------------------------- type conversion


def test_list_override_becomes_tuple_of_floats():
    cfg = load_config(overrides=["datagen.split_fractions=[0.5,0.25,0.25]"])
    assert cfg.datagen.split_fractions == (0.5, 0.25, 0.25)
    assert type(cfg.datagen.split_fractions) is tuple
    cfg = load_config(overrides=["datagen.split_fractions=[1, 0, 0]"])
    assert cfg.datagen.split_fractions == (1.0, 0.0, 0.0)
    assert all(type(v) is float for v in cfg.datagen.split_fractions)


def test_int_for_float_key_is_accepted_as_float(tmp_path):
    cfg = load_config(overrides=["datagen.camera_fov_deg=40"])
    assert cfg.datagen.camera_fov_deg == 40.0
    assert type(cfg.datagen.camera_fov_deg) is float
    f = write_toml(tmp_path / "c.toml", "[datagen]\ncamera_fov_deg = 41\n")
    assert type(load_config(files=[f]).datagen.camera_fov_deg) is float


def test_string_override_without_quotes():
    assert load_config(overrides=["datagen.objects=blocks"]).datagen.objects == "blocks"
    assert load_config(overrides=['datagen.objects="blocks"']).datagen.objects == "blocks"
    assert load_config(overrides=["run_root=some/where"]).run_root == "some/where"


def test_global_keys_by_plain_or_global_prefix():
    assert load_config(overrides=["seed=5"]).seed == 5
    assert load_config(overrides=["global.seed=6"]).seed == 6


def test_bool_override():
    assert load_config(overrides=["datagen.write_rgb=true"]).datagen.write_rgb is True


def test_config_is_frozen():
    cfg = load_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 3  # type: ignore[misc]


# --------------------------------------------------------------------------- errors


def test_unknown_key_suggests_closest_first():
    with pytest.raises(ConfigError) as info:
        load_config(overrides=["datagen.scene=3"])
    msg = str(info.value)
    assert "'datagen.scene'" in msg
    assert "Did you mean 'datagen.scenes'?" in msg
    assert "Allowed keys here: scenes," in msg  # closest match first
    assert "image_size" in msg  # the other keys are listed too


def test_unknown_top_level_key():
    with pytest.raises(ConfigError, match="unknown config key 'sed'.*Did you mean 'seed'"):
        load_config(overrides=["sed=1"])


def test_unknown_key_far_from_all_gives_no_guess():
    with pytest.raises(ConfigError) as info:
        load_config(overrides=["datagen.qqqqqqqq=1"])
    assert "Did you mean" not in str(info.value)
    assert "Allowed keys here:" in str(info.value)


@pytest.mark.parametrize(
    ("override", "key", "type_name"),
    [
        ("datagen.scenes=3.5", "datagen.scenes", "int"),
        ("datagen.scenes=true", "datagen.scenes", "int"),
        ("datagen.write_rgb=maybe", "datagen.write_rgb", "bool"),
        ("datagen.write_rgb=1", "datagen.write_rgb", "bool"),
        ("datagen.camera_fov_deg=wide", "datagen.camera_fov_deg", "float"),
        ("datagen.split_fractions=[0.5,0.5]", "datagen.split_fractions", "list of 3 values"),
    ],
)
def test_bad_type_names_key_and_type(override, key, type_name):
    with pytest.raises(ConfigError) as info:
        load_config(overrides=[override])
    msg = str(info.value)
    assert f"'{key}'" in msg
    assert type_name in msg


def test_override_without_equals_sign():
    with pytest.raises(ConfigError, match="expected section.key=value"):
        load_config(overrides=["datagen.scenes"])


def test_override_of_a_whole_section():
    with pytest.raises(ConfigError, match="'datagen' is a section"):
        load_config(overrides=["datagen=3"])


def test_unknown_preset_lists_presets():
    with pytest.raises(ConfigError) as info:
        load_config("smok")
    msg = str(info.value)
    assert "unknown preset 'smok'" in msg
    for name in ("cpu", "paper", "smoke"):
        assert name in msg
    assert config.available_presets() == ["cpu", "paper", "smoke"]


def test_invalid_value_is_config_error():
    with pytest.raises(ConfigError, match="min_objects"):
        load_config(overrides=["datagen.min_objects=40", "datagen.max_objects=32"])
    with pytest.raises(ConfigError, match=r"\[objects\].*coacd_threshold"):
        load_config(overrides=["objects.coacd_threshold=5"])


def test_unknown_key_in_file_names_the_file(tmp_path):
    f = write_toml(tmp_path / "mine.toml", "[datagen]\nscenez = 3\n")
    with pytest.raises(ConfigError) as info:
        load_config(files=[f])
    msg = str(info.value)
    assert str(f) in msg
    assert "datagen.scenez" in msg
    assert "Did you mean 'datagen.scenes'" in msg


def test_unknown_section_in_file_names_the_file(tmp_path):
    f = write_toml(tmp_path / "mine.toml", "[datagn]\nscenes = 3\n")
    with pytest.raises(ConfigError, match="'datagn'.*mine.toml.*Did you mean 'datagen'"):
        load_config(files=[f])


def test_bad_type_in_file_names_key_and_file(tmp_path):
    f = write_toml(tmp_path / "mine.toml", '[datagen]\nscenes = "many"\n')
    with pytest.raises(ConfigError) as info:
        load_config(files=[f])
    msg = str(info.value)
    assert "'datagen.scenes'" in msg and "int" in msg and str(f) in msg


def test_scalar_where_a_section_is_expected(tmp_path):
    f = write_toml(tmp_path / "mine.toml", "datagen = 3\n")
    with pytest.raises(ConfigError, match="is a section"):
        load_config(files=[f])


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(files=[tmp_path / "nope.toml"])
    f = write_toml(tmp_path / "broken.toml", "[datagen\nscenes = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(files=[f])


# --------------------------------------------------------------------------- printing


def test_to_toml_round_trips(tmp_path):
    cfg = load_config(
        "smoke",
        overrides=[
            "seed=11",
            "datagen.split_fractions=[0.6,0.2,0.2]",
            "datagen.write_rgb=true",
            "datagen.objects=blocks",
            "run_root=" + str(tmp_path / "runs"),
        ],
    )
    text = to_toml(cfg)
    data = tomllib.loads(text)
    assert data["datagen"]["scenes"] == 20
    assert data["seed"] == 11
    f = write_toml(tmp_path / "resolved.toml", text)
    # The file holds every key, so it gives the same config over any preset.
    assert load_config(files=[f]) == cfg
    assert load_config("cpu", files=[f]) == cfg


def test_to_toml_of_some_keys():
    cfg = load_config("smoke")
    data = tomllib.loads(to_toml(cfg, ("seed", "datagen")))
    assert set(data) == {"seed", "datagen"}
    assert data["datagen"]["scenes"] == 20
    assert "# number of scenes in the dataset" in to_toml(cfg, ("datagen",))


def test_the_object_set_is_named_by_its_consumers_only(tmp_path):
    # One key per consumer: a user's objects.set would be overwritten by the stage graph for
    # every consumer, so it is refused with the keys to use instead.
    with pytest.raises(ConfigError, match="not a setting.*datagen.objects.*pushdqn.objects"):
        load_config("smoke", overrides=["objects.set=blocks"])
    path = tmp_path / "objects.toml"
    path.write_text('[objects]\nset = "blocks"\n')
    with pytest.raises(ConfigError, match="objects.set' in config file"):
        load_config("smoke", [path])
    # `pipelines run objects` decomposes the dataset's set.
    assert load_config("smoke", overrides=["datagen.objects=blocks"]).objects.set == "blocks"
    assert "set =" not in to_toml(load_config("smoke"), ["objects"])
