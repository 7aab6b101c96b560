"""Profiles: the shipped ones load, broken ones fail with file, dotted key, value and a hint."""

import json
from pathlib import Path

import pytest

from groundstation.cli import main
from groundstation.profile import (
    PROFILES_DIR,
    Profile,
    ProfileError,
    load_profile,
    load_with_overrides,
    profile_from_dict,
    profile_schema,
)


@pytest.mark.parametrize("path", sorted(PROFILES_DIR.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_profiles_load_and_their_files_exist(path):
    profile = load_profile(path)
    assert profile.calibration_path.is_file()


def test_default_profile_matches_the_paper():
    p = load_profile()
    large, small = p.target.markers
    assert (large.dictionary, large.id, large.side_length_m) == ("DICT_4X4_1000", 997, 0.150)
    assert (small.dictionary, small.id, small.side_length_m) == ("DICT_ARUCO_ORIGINAL", 5, 0.025)
    assert (p.estimation.alpha, p.estimation.n_max) == (0.85, 8)
    w = p.estimation.weights
    assert (w.x, w.y, w.z, w.psi) == (0.275, 0.306, 0.728, 0.469)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "broken.toml"
    path.write_text(text)
    return path


def test_misspelt_key_names_file_dotted_key_and_suggestion(tmp_path):
    path = _write(tmp_path, "[estimation]\nalpah = 0.8\n")
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    msg = str(info.value)
    assert str(path) in msg
    assert "estimation.alpah: unknown key" in msg
    assert "did you mean 'estimation.alpha'" in msg


def test_bad_value_names_key_and_value(tmp_path):
    path = _write(tmp_path, "[estimation]\nn_max = -3\n[camera]\nframe_rate_hz = 'fast'\n")
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    msg = str(info.value)
    assert "estimation.n_max = -3" in msg
    assert "camera.frame_rate_hz = 'fast'" in msg


def test_bad_marker_dictionary_in_a_list(tmp_path):
    path = _write(
        tmp_path,
        '[[target.markers]]\nname = "large"\ndictionary = "DICT_4X4_100O"\nid = 1\n'
        "side_length_m = 0.1\n",
    )
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    assert "target.markers[0].dictionary = 'DICT_4X4_100O'" in str(info.value)
    assert "DICT_4X4_100" in str(info.value)


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(ProfileError, match="not valid TOML"):
        load_profile(_write(tmp_path, "[estimation\n"))
    with pytest.raises(ProfileError, match="file not found"):
        load_profile(tmp_path / "nope.toml")


def test_relative_paths_resolve_against_the_profile(tmp_path):
    path = _write(tmp_path, '[camera]\ncalibration = "cal/lens.yaml"\n')
    assert load_profile(path).calibration_path == (tmp_path / "cal" / "lens.yaml").resolve()


def test_shipped_schema_is_current():
    shipped = json.loads((PROFILES_DIR / "profile.schema.json").read_text())
    assert shipped == profile_schema(), (
        "run: groundstation profile schema --out groundstation/profiles/profile.schema.json"
    )


def test_profile_check_command(tmp_path, capsys):
    assert main(["profile", "check", str(PROFILES_DIR / "default.toml")]) == 0
    assert main(["profile", "check", str(_write(tmp_path, "[radio]\nurl = 'x'\n"))]) == 2
    assert "radio.url: unknown key; did you mean 'radio.uri'?" in capsys.readouterr().err
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00[radio]")
    assert main(["profile", "check", str(binary)]) == 2
    assert "not a text file" in capsys.readouterr().err
    # The ok one is still checked and reported when another in the same call is not.
    assert main(["profile", "check", "default", str(binary)]) == 2
    assert ": ok (profile 'default')" in capsys.readouterr().out


def test_profile_schema_to_an_unwritable_path_is_one_line(tmp_path, capsys):
    assert main(["profile", "schema", "--out", str(tmp_path / "no" / "such" / "s.json")]) == 4
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write" in err


def test_unknown_top_level_section_lists_nothing_silently():
    """An unknown section is never dropped silently: it is refused by name, with the closest
    section suggested, or the settable sections listed when none is close."""
    with pytest.raises(ProfileError) as info:
        profile_from_dict({"plannner": {"search_time_s": 5}})
    assert info.value.problems == ["plannner: unknown key; did you mean 'planner'?"]
    with pytest.raises(ProfileError) as info:
        profile_from_dict({"zzz": {}})
    (problem,) = info.value.problems
    known = problem.split("known keys here: ", 1)[1].split(", ")
    assert problem.startswith("zzz: unknown key;")
    assert known == sorted(Profile.model_fields.keys() - {"base_dir"})  # not the internal one


def test_a_number_given_to_a_text_setting_is_its_text():
    """`--set camera.source=0` means camera device 0 (the text "0"), as the README says."""
    profile = load_with_overrides(assignments=["camera.source=0"])
    assert profile.camera.source == "0"
    with pytest.raises(ProfileError, match="planner"):
        load_with_overrides(assignments=["planner.rate_hz=fast"])
