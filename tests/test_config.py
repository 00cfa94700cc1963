"""Scene files: every paper scene's TOML loads, its keys are options of the scene, the command line overrides it,
and a bad file or key is an error naming it (exit 2, nothing written)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from omm_magnets.arguments import config_tokens, load_config
from omm_magnets.cli import expand_config, main
from omm_magnets.runs import scene_modules, scene_parser

SYSTEMS = Path(__file__).resolve().parents[1] / "systems"
SCENE_FILES = sorted(SYSTEMS.glob("*.toml"))


@pytest.mark.parametrize("path", SCENE_FILES, ids=[p.stem for p in SCENE_FILES])
def test_every_scene_file_is_a_valid_set_of_options(path):
    assert path.stem in scene_modules(), f"{path.name} names no scene"
    parser = scene_parser(path.stem)
    config = load_config(path)
    args = parser.parse_args(config_tokens(parser, config) + ["--out", "x"])
    for key, value in config.items():
        parsed = getattr(args, key.replace("-", "_"))
        assert parsed == pytest.approx(value) if isinstance(value, float) else parsed == value or \
            list(parsed) == value


def test_command_line_overrides_the_file(tmp_path):
    config = tmp_path / "ring.toml"
    config.write_text("n = 8\nradius = 2.5e-3\nperiods = 1.0\n")
    argv = expand_config(["run", "ring", "--config", str(config), "--n", "10", "--out", "o"])
    args = scene_parser("ring").parse_args(argv[2:])
    assert args.n == 10 and args.radius == 2.5e-3 and args.periods == 1.0


def test_a_run_from_a_file_equals_the_same_run_from_options(tmp_path):
    options = {"n": 8, "periods": 1.0, "dt": 2e-5, "contact_stiffness": 4.4e6, "no_pictures": True}
    config = tmp_path / "ring.toml"
    config.write_text("".join(f"{k} = {str(v).lower() if isinstance(v, bool) else v}\n" for k, v in options.items()))
    assert main(["run", "ring", "--config", str(config), "--no-progress", "--out", str(tmp_path / "a")]) == 0
    assert main(["run", "ring", "--n", "8", "--periods", "1", "--dt", "2e-5", "--contact-stiffness", "4.4e6",
                 "--no-pictures", "--no-progress", "--out", str(tmp_path / "b")]) == 0
    a, b = (json.loads((tmp_path / d / "summary.json").read_text())["results"] for d in "ab")
    assert a["Omega_N2"] == b["Omega_N2"]          # the same run, bit for bit


@pytest.mark.parametrize("text,message", [("radiuss = 1e-3\n", "unknown key 'radiuss'"),
                                          ("n = [\n", "not valid TOML"),
                                          ("[ring]\nn = 8\n", "tables are not options"),
                                          ("no_pictures = 3\n", "true or false")])
def test_bad_scene_files_are_refused_naming_the_problem(tmp_path, capsys, text, message):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    assert main(["run", "ring", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_sweep_takes_the_file_as_fixed_options_and_set_overrides_it(tmp_path):
    config = tmp_path / "ring.toml"
    config.write_text("periods = 1.0\nradius = 2.5e-3\n")
    argv = expand_config(["sweep", "ring", "--config", str(config), "--set", "radius=3e-3", "--param", "n=8,9",
                          "--out", "o"])
    sets = [value for flag, value in zip(argv, argv[1:]) if flag == "--set"]
    assert sorted(sets) == ["periods=1.0", "radius=3e-3"]
