"""The worked examples of ``run spheres`` shipped in ``systems/examples/`` (issue 30, docs/spheres.md): each scene
file is a valid set of options that runs (a few steps in the default run; whole, with its outcome checked, in the
slow one), and a scene file is validated with the command line's own messages."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from omm_magnets.cli import main as cli_main
from omm_magnets.trajectory import load_trajectory

EXAMPLES = Path(__file__).resolve().parents[1] / "systems" / "examples"
NAMES = ("ring_closing", "cube_knocked", "chain_rotating_field", "mixed_chain")
A = 3e-3


def exit_code(argv) -> int:
    """``omm-magnets ARGV``'s exit status (argparse's refusals exit through SystemExit)."""
    try:
        return cli_main(argv)
    except SystemExit as stop:
        return int(stop.code)


def run_example(name, out, *extra):
    return cli_main(["run", "spheres", "--config", str(EXAMPLES / f"{name}.toml"), "--no-pictures", "--no-progress",
                     *extra, "--out", str(out)])


@pytest.mark.parametrize("name", NAMES)
def test_every_example_scene_file_runs(name, tmp_path):
    """20 steps of each (the scene file's options, its CSV found beside it, the duration overridden)."""
    assert run_example(name, tmp_path / name, "--duration", "2e-4") == 0
    summary = json.loads((tmp_path / name / "summary.json").read_text())
    assert summary["frames"] >= 2 and summary["parameters"]["integrator"] == "native"
    assert (Path(__file__).resolve().parents[1] / "docs" / "figures" / f"spheres_{name}.png").exists()


def test_a_scene_file_is_refused_with_the_command_lines_messages(tmp_path, capsys):
    (tmp_path / "s.csv").write_text("x,y,z,mx,my,mz\n0,0,0.003,1,0,0\n")
    cases = (('youngs-modulus = -1', "--youngs-modulus"), ('contact = "elastic"', "--contact"),
             ('friction = 0.3', "--friction"), ('wall = [[0, 0, 0, 0, 0, 0, 0.3]]', "--wall 1"),
             ('field-rotating = [0.01, 2.0, 0.0, 0.0, 0.0]', "--field-rotating"), ('walls = 3', "unknown key 'walls'"))
    for line, message in cases:
        (tmp_path / "scene.toml").write_text(f'input = "s.csv"\n{line}\n')
        assert exit_code(["run", "spheres", "--config", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "o")]) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "o").exists()
    # the same option on the command line gives the same words
    assert exit_code(["run", "spheres", "--input", str(tmp_path / "s.csv"), "--youngs-modulus", "-1", "--out",
                      str(tmp_path / "o")]) == 2
    assert "--youngs-modulus" in capsys.readouterr().err


@pytest.mark.slow
def test_the_examples_do_what_they_say(tmp_path):
    """Whole runs (about 30 s together here): the open ring closes (its ends touch), the knocked cube travels and
    tips (its top layer moves by more than a sphere), the chain turns with the field (a quarter turn: along y at the
    end, within 15 degrees), the steel balls are stopped by the chain (slower than they were thrown)."""
    for name in NAMES:
        assert run_example(name, tmp_path / name) == 0
    ring = load_trajectory(tmp_path / "ring_closing" / "trajectory.h5").positions[-1]
    assert np.linalg.norm(ring[0] - ring[-1]) < 2 * A * 1.02
    cube = load_trajectory(tmp_path / "cube_knocked" / "trajectory.h5")
    assert np.abs(cube.positions[-1, 2::3] - cube.positions[0, 2::3]).max() > 2 * A
    chain = load_trajectory(tmp_path / "chain_rotating_field" / "trajectory.h5").positions[-1]
    axis = chain[-1] - chain[0]
    assert abs(axis[0]) < np.sin(np.radians(15)) * np.linalg.norm(axis)
    mixed = load_trajectory(tmp_path / "mixed_chain" / "trajectory.h5")
    assert mixed.velocities[-1, 6:, 0].max() < 0.3
