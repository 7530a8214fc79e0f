"""The settings tree: printed as TOML, read back, refused with one line, kept in the report."""

from __future__ import annotations

import json
import tomllib
from dataclasses import fields

import pytest

from evaluation.cli import build_parser, main, resolve_settings
from evaluation.settings import (
    BackendSelection,
    Excitation,
    Scenario,
    Settings,
    apply_mapping,
    load_settings,
    setting_keys,
    to_dict,
    to_toml,
)
from frontend.errors import AcousticSlamError
from frontend.settings import FrontendMethod


def test_config_prints_every_key_as_toml_that_reads_back_as_the_defaults(capsys):
    assert main(["config"]) == 0
    text = capsys.readouterr().out
    parsed = tomllib.loads(text)
    assert apply_mapping(Settings(), parsed) == Settings()
    printed = {f"{section}.{key}" for section, values in parsed.items() for key in values}
    unset = {key for key in setting_keys() if f"# {key.split('.')[1]} =" in text}
    assert printed | unset == set(setting_keys())
    # every key has its meaning written above it
    import re

    lines = text.splitlines()
    for i, line in enumerate(lines):
        if re.match(r"^(# )?[a-z_0-9]+ =", line):  # a key, set or left unset
            assert lines[i - 1].startswith("# ") and len(lines[i - 1]) > 10, line


def test_a_partial_file_changes_only_its_keys(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[scenario]\nsteps = 12\nroom = [6, 5, 3]\nstart = [1, 1, 1]\n[frontend]\nmethod = "thesis"\n'
                    "[factor_graph]\nhuber_k = 2.0\n")
    settings = load_settings(path)
    assert settings.scenario.steps == 12 and settings.scenario.room == (6.0, 5.0, 3.0)
    assert settings.frontend.method is FrontendMethod.THESIS
    assert settings.factor_graph.huber_k == 2.0
    assert settings.association == Settings().association and settings.planner == Settings().planner


@pytest.mark.parametrize(
    "text, words",
    [
        ("[scenario]\nstepz = 3\n", ["unknown setting scenario.stepz"]),
        ("[scenery]\nsteps = 3\n", ["unknown section [scenery]"]),
        ('[scenario]\nsteps = "many"\n', ["scenario.steps must be a whole number"]),
        ("[scenario]\nsteps = -3\n", ["--steps (scenario.steps) must be", ">= 0", "got -3"]),
        ("[association]\nmin_confidence = 1.5\n", ["association.min_confidence", "<= 1"]),
        ("[scenario]\nroom = [1, 2]\n", ["scenario.room must be a list of 3 numbers"]),
        ('[frontend]\nmethod = "magic"\n', ["frontend.method must be one of thesis, default"]),
        ("[ekf]\nvertical_limit = true\n", ["ekf.vertical_limit must be a number"]),
        ("[scenario\nsteps = 3\n", ["not valid TOML"]),
    ],
)
def test_a_bad_file_is_one_line_naming_the_key_and_exit_status_2(tmp_path, capsys, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["explore", "--config", str(path), "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and all(word in err[0] for word in words), err
    assert not (tmp_path / "never").exists()


def test_none_unsets_an_optional_key_whose_default_is_set(tmp_path, capsys):
    # TOML has no null; the printed tree says which keys "none" unsets
    assert Settings().frontend.max_peaks is not None and Settings().frontend.equalize_misfit is not None
    assert main(["config"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert '("none" unsets it)' in lines[lines.index(f"max_peaks = {Settings().frontend.max_peaks}") - 1]
    path = tmp_path / "mine.toml"
    path.write_text('[frontend]\nmax_peaks = "none"\nequalize_misfit = "none"\n')
    settings = load_settings(path)
    assert settings.frontend.max_peaks is None and settings.frontend.equalize_misfit is None
    assert settings.scenario == Settings().scenario
    # a key that cannot be unset still refuses it in one line
    path.write_text('[scenario]\nsteps = "none"\n')
    assert main(["explore", "--config", str(path), "--out", str(tmp_path / "never")]) == 2
    assert "scenario.steps must be a whole number" in capsys.readouterr().err


def test_a_missing_config_file_is_one_line(tmp_path, capsys):
    assert main(["explore", "--config", str(tmp_path / "none.toml"), "--out", str(tmp_path / "never")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_flags_override_the_file_and_default_to_the_tree(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("[scenario]\nsteps = 12\nseed = 4\n")
    args = build_parser().parse_args(["explore", "--config", str(path), "--steps", "7", "--frontend", "thesis"])
    settings = resolve_settings(args)
    assert settings.scenario.steps == 7 and settings.scenario.seed == 4
    assert settings.frontend.method is FrontendMethod.THESIS
    # no flag given: every value is the tree's own default, not a second copy in the parser
    assert resolve_settings(build_parser().parse_args(["explore"])) == Settings()


@pytest.mark.parametrize("flags, words", [
    (["--material", "wood_1.6cm"], "--material (scenario.material) needs --engine pyroomacoustics"),
    (["--scattering", "0.5"], "--scattering needs --engine pyroomacoustics"),
    (["--engine", "pyroomacoustics", "--diffuse-tail"], "--diffuse-tail (scenario.diffuse_tail) is the built-in engine's"),
    (["--engine", "pyroomacoustics", "--pulse", "sinc"], "--pulse (scenario.pulse) is the built-in engine's"),
    (["--reflection", "0.5", "--absorption", "0.3"], "--reflection and --absorption both"),
])
def test_an_option_the_engine_would_leave_out_is_refused_in_one_line(tmp_path, capsys, flags, words):
    assert main(["explore", *flags, "--steps", "0", "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "never").exists()


def test_a_reflection_flag_wins_over_the_files_absorption(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("[scenario]\nabsorption = 0.5\n")
    settings = resolve_settings(build_parser().parse_args(["explore", "--config", str(path), "--reflection", "0.7"]))
    assert settings.scenario.absorption is None and settings.scenario.wall_reflection == 0.7
    from_file = resolve_settings(build_parser().parse_args(["explore", "--config", str(path)]))
    assert from_file.scenario.wall_reflection == pytest.approx(0.5**0.5)


def test_every_flag_is_a_key_of_the_tree():
    parser = build_parser()
    explore = next(a for a in parser._actions if a.dest == "command").choices["explore"]
    keys = set(setting_keys())
    dotted = [a.dest for a in explore._actions if "." in a.dest]
    assert dotted and set(dotted) <= keys
    assert all(a.default is None for a in explore._actions if "." in a.dest)


def test_enums_take_their_values_and_refuse_others():
    assert Scenario(excitation="ideal").excitation is Excitation.IDEAL
    assert Scenario(backend="ekf").backend.kinds()[0].value == "ekf"
    assert len(BackendSelection.ALL.kinds()) == 3
    with pytest.raises(AcousticSlamError, match="--excitation"):
        Scenario(excitation="chirp")


def test_a_start_outside_the_room_says_so_and_hints_at_the_default():
    with pytest.raises(AcousticSlamError, match="outside the room") as caught:
        Scenario(room=(5.0, 5.0, 3.0))
    assert "--start defaults to 1.5,1.5,5" in str(caught.value)
    with pytest.raises(AcousticSlamError) as caught:
        Scenario(room=(5.0, 5.0, 3.0), start=(6.0, 1.0, 1.0))
    assert "defaults" not in str(caught.value)


def test_a_run_is_repeated_from_its_report_alone(tmp_path, capsys):
    first = tmp_path / "first"
    flags = ["--room", "5,4,3", "--start", "1.2,1.3,1.1", "--steps", "6", "--snr-db", "30", "--seed", "9",
             "--odometry-noise", "0.02,2", "--backend", "factor-graph"]
    assert main(["explore", *flags, "--out", str(first)]) == 0
    report = json.loads((first / "report.json").read_text())
    assert report["settings"] == to_dict(Settings(Scenario(room=(5.0, 4.0, 3.0), start=(1.2, 1.3, 1.1), steps=6,
                                                           snr_db=30.0, seed=9, odometry_noise=(0.02, 2.0),
                                                           backend="factor-graph")))
    assert {f.name for f in fields(Settings)} == set(report["settings"])
    second = tmp_path / "second"
    assert main(["explore", "--config", str(first / "report.json"), "--out", str(second)]) == 0
    again = json.loads((second / "report.json").read_text())
    for r in (report, again):
        r.pop("timing_ms"), r.pop("wall_time_s")
    assert again == report


def test_version_and_help_exit_zero(capsys):
    with pytest.raises(SystemExit) as caught:
        main(["--version"])
    assert caught.value.code == 0 and "acoustic-slam" in capsys.readouterr().out
    # every command's help, whose texts (the settings' docs) hold per cent signs
    for command in ("explore", "record", "evaluate", "sweep", "config", "reproduce"):
        with pytest.raises(SystemExit) as caught:
            main([command, "--help"])
        assert caught.value.code == 0 and "usage" in capsys.readouterr().out


def test_the_printed_tree_is_a_valid_file_for_explore(tmp_path, capsys):
    path = tmp_path / "all.toml"
    path.write_text(to_toml())
    assert load_settings(path) == Settings()
