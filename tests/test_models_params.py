"""The UVMS parameter file: shipped defaults, validation, overrides."""

from __future__ import annotations

import pytest

from models import ParameterError, Params, default_params_dict, load_params


def test_shipped_parameters_load_and_carry_design_numbers():
    p = load_params()
    assert isinstance(p, Params)
    assert p["thrusters.max_thrust"] == 51.5
    assert p["geometry.working_link_lengths"] == (0.25, 0.25, 0.15)
    assert p["control.search_period"] == 0.05


def test_missing_key_is_named():
    tree = default_params_dict()
    del tree["valve"]["viscous"]
    with pytest.raises(ParameterError, match=r"missing key 'valve\.viscous'"):
        load_params(tree)


def test_unknown_key_is_named():
    tree = default_params_dict()
    tree["plant"]["backlash"]["gap_mm"] = 1.0
    with pytest.raises(ParameterError, match=r"unknown key 'plant\.backlash\.gap_mm'"):
        load_params(tree)


def test_wrong_kind_and_range_are_named():
    tree = default_params_dict()
    tree["control"]["kp"] = [100.0, 100.0]
    with pytest.raises(ParameterError, match=r"'control\.kp' must be a list of 4 numbers"):
        load_params(tree)
    with pytest.raises(ParameterError, match=r"'vehicle\.mass' must be > 0"):
        load_params(overrides={"vehicle.mass": -1.0})
    with pytest.raises(ParameterError, match=r"'plant\.current\.enabled' must be a bool"):
        load_params(overrides={"plant.current.enabled": 1.0})
    with pytest.raises(ParameterError, match=r"'geometry\.working_elbow' must be \+1 or -1"):
        load_params(overrides={"geometry.working_elbow": 0.5})


def test_file_with_missing_key(tmp_path):
    text = (tmp_path / "ok.toml")
    import tomllib

    from models.params import _default_text

    source = _default_text()
    text.write_text(source)
    assert load_params(text)["valve.viscous"] == 0.3
    broken = tmp_path / "broken.toml"
    broken.write_text(source.replace("viscous = 0.3\n", ""))
    assert "viscous" not in tomllib.loads(broken.read_text())["valve"]
    with pytest.raises(ParameterError, match=r"broken\.toml: missing key 'valve\.viscous'"):
        load_params(broken)


def test_overrides_are_validated_and_do_not_touch_the_defaults():
    changed = load_params(overrides={"plant.backlash.enabled": False, "control.kp": (1, 2, 3, 4)})
    assert changed["plant.backlash.enabled"] is False
    assert changed["control.kp"] == (1, 2, 3, 4)
    assert load_params()["plant.backlash.enabled"] is True
    with pytest.raises(ParameterError, match=r"unknown key 'plant\.nope'"):
        load_params(overrides={"plant.nope": 1})
    with pytest.raises(ParameterError, match="unknown key"):
        load_params()["no.such.key"]


def test_overrides_of_overrides_name_their_source_once():
    from models import load_params

    once = load_params().with_overrides({"plant.current.enabled": False})
    twice = once.with_overrides({"plant.current.enabled": True})
    assert repr(twice).count("with overrides") == 1
    assert twice["plant.current.enabled"] is True
