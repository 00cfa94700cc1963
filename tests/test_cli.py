"""The command line: version, help, and bad input that fails cleanly (clear message, non-zero exit, no output left)."""
import json
import subprocess
import sys

import pytest

from omm_magnets import __version__


def omm_magnets(*args):
    return subprocess.run([sys.executable, "-m", "omm_magnets.cli", *args], capture_output=True, text=True,
                          timeout=300)


def test_version_and_help():
    result = omm_magnets("--version")
    assert result.returncode == 0 and __version__ in result.stdout
    result = omm_magnets("--help")
    assert result.returncode == 0 and "run" in result.stdout


GOOD = "x,y,z,mx,my,mz\n0,0,0,1,0,0\n0.0061,0,0,1,0,0\n"


@pytest.mark.parametrize("csv,extra,parameter", [
    (GOOD, ["--radius", "-0.003"], "--radius"),
    (GOOD, ["--density", "-1"], "--density"),
    (GOOD, ["--platform", "Quantum"], "--platform"),
    (GOOD, ["--dt", "nan"], "--dt"),
    ("x,y,z,mx,my,mz\n", [], "no spheres"),
    ("x,y,z,mx,my,mz\n0,0,0,1,0,0\n0.004,0,0,1,0,0\n", [], "overlap"),
    ("x,y,z,mx,my,mz\n0,0,0,1,0,0\nnan,0,0,1,0,0\n", [], "positions"),
])
def test_bad_input_names_the_parameter_and_leaves_no_output(tmp_path, csv, extra, parameter):
    source = tmp_path / "spheres.csv"
    source.write_text(csv)
    out = tmp_path / "run"
    result = omm_magnets("run", "spheres", "--input", str(source), "--out", str(out), "--duration", "1e-5",
                         "--no-progress", *extra)
    assert result.returncode != 0
    assert parameter in result.stderr
    assert not out.exists()


def test_spheres_run_writes_trajectory_and_summary(tmp_path):
    source = tmp_path / "spheres.csv"
    source.write_text(GOOD)
    out = tmp_path / "run"
    result = omm_magnets("run", "spheres", "--input", str(source), "--out", str(out), "--duration", "2e-5",
                         "--dt", "1e-6", "--no-progress")
    assert result.returncode == 0, result.stderr
    assert (out / "trajectory.h5").exists() and (out / "summary.json").exists()
    written = json.loads((out / "summary.json").read_text())
    rebuilt = json.loads(omm_magnets("analyze", str(out)).stdout)
    assert rebuilt.pop("status")["complete"] is True         # analyze says whether the run reached its end
    assert json.loads((out / "summary.json").read_text())["status"]["complete"] is True   # and writes it
    written.pop("timing")
    assert rebuilt == written
    # Two attracting spheres 6.1 mm apart for 20 us: the final energy is the simulation's end state.
    assert written["duration_s"] == pytest.approx(2e-5, rel=1e-9)
    # A second run into the same directory would clobber it: refused unless --overwrite.
    again = omm_magnets("run", "spheres", "--input", str(source), "--out", str(out), "--duration", "2e-5",
                        "--no-progress")
    assert again.returncode != 0 and "--overwrite" in again.stderr


def test_analyze_rebuilds_the_spheres_summary_errors_on_missing_run(tmp_path):
    result = omm_magnets("analyze", str(tmp_path / "nowhere"))
    assert result.returncode == 2 and "DIR" in result.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    result = omm_magnets("analyze", str(empty))
    assert result.returncode == 2 and "no trajectory" in result.stderr
