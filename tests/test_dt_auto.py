"""``--dt auto`` (the default of every run command): the step of omm_magnets.stability's rule, printed with its
reason; a number overrides it; anything else is refused naming --dt."""
from __future__ import annotations

import json

import pytest

from omm_magnets.cli import main
from omm_magnets.stability import auto_time_step
from omm_magnets.systems.ring import RingScene
from omm_magnets.trajectory import load_trajectory


def test_ring_default_step_is_the_rule_and_says_why(tmp_path, capsys):
    assert main(["run", "ring", "--n", "8", "--periods", "1", "--no-pictures", "--no-progress",
                 "--out", str(tmp_path / "auto")]) == 0
    printed = capsys.readouterr().out
    rule, reason = auto_time_step(RingScene(8))
    assert f"--dt auto: {rule:.4g} s" in printed and reason in printed
    assert load_trajectory(tmp_path / "auto" / "trajectory.h5").parameters["dt"] == rule


def test_a_number_overrides_the_rule(tmp_path, capsys):
    assert main(["run", "ring", "--n", "8", "--periods", "1", "--dt", "2e-6", "--no-pictures", "--no-progress",
                 "--out", str(tmp_path / "fixed")]) == 0
    assert "--dt auto" not in capsys.readouterr().out
    assert load_trajectory(tmp_path / "fixed" / "trajectory.h5").parameters["dt"] == 2e-6


@pytest.mark.parametrize("value", ["fast", "0", "-1e-6"])
def test_a_bad_step_is_refused_naming_dt(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "ring", "--n", "8", "--dt", value, "--out", str(tmp_path / "bad")])
    assert exit_.value.code == 2 and "--dt" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_spheres_rule_takes_the_initial_speed(tmp_path, capsys):
    csv = tmp_path / "pair.csv"
    csv.write_text("x,y,z,mx,my,mz,vx,vy,vz\n-0.0035,0,0.01,0,0,1,1,0,0\n0.0035,0,0.01,0,0,1,-1,0,0\n")
    assert main(["run", "spheres", "--input", str(csv), "--duration", "2e-4", "--no-pictures", "--no-progress",
                 "--out", str(tmp_path / "pair")]) == 0
    printed = capsys.readouterr().out
    assert "--dt auto:" in printed and "impact" in printed
    summary = json.loads((tmp_path / "pair" / "summary.json").read_text())
    assert summary["frames"] > 1
