"""Robustness (issue 12): checkpoints and --resume, output that survives SIGKILL/SIGINT/SIGTERM, one clear error
(exit 2, one line naming the parameter, nothing written) for every bad input.

``python tests/test_robustness.py`` runs every bad-input case and writes the table of inputs and messages in
docs/robustness.md.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import tables
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omm_magnets.checkpoint import Checkpoint, checkpoint_path, read_checkpoint, write_checkpoint
from cli_runner import run_cli as cli
from omm_magnets.trajectory import MagnetTrajectoryFile
from omm_magnets.units import SphereUnits
from omm_magnets.validation import PHYSICAL_RANGES

ROOT = Path(__file__).resolve().parents[1]
#: A ring that runs a few seconds on the Reference platform: 8 spheres, 2585 steps a period at the default dt.
RING = ["run", "ring", "--n", "8", "--no-pictures", "--no-progress"]
FRAME_NODES = ("coordinates", "time", "positions", "directions", "velocities", "angular_velocities", "step")


# ------------------------------------------------------------------------------------------------ helpers


def tree(directory: Path) -> dict:
    """Every path below ``directory`` with its size and modification time (to see that nothing changed)."""
    return {str(p.relative_to(directory)): (p.stat().st_size, p.stat().st_mtime_ns) if p.is_file() else None
            for p in sorted(directory.rglob("*"))}


def frames(path) -> dict:
    """Every per-frame dataset of a trajectory file as arrays."""
    with tables.open_file(str(path)) as handle:
        data = {name: handle.get_node("/", name).read() for name in FRAME_NODES if f"/{name}" in handle}
        if "/energies" in handle:
            for node in handle.root.energies:
                data[f"energies/{node.name}"] = node.read()
    return data


def assert_whole_frames(path) -> int:
    """Every dataset of ``path`` has the same number of frames, and steps increase; that number."""
    data = frames(path)
    lengths = {name: len(array) for name, array in data.items()}
    assert len(set(lengths.values())) == 1, lengths
    assert np.all(np.diff(data["step"]) > 0)
    return next(iter(lengths.values()))


def small_trajectory(path, n_frames=3, scene="ring"):
    """A trajectory file of 4 spheres with ``n_frames`` frames, written directly (no simulation)."""
    with MagnetTrajectoryFile(path, "w", overwrite=True) as file:
        file.write_header(4, SphereUnits(3e-3, 1.195, 7500.0), {"scene": scene}, scene=scene)
        for k in range(n_frames):
            x = np.arange(12.0).reshape(4, 3) * 1e-3
            file.write(time=k * 1e-3, positions=x, directions=np.tile([0.0, 0.0, 1.0], (4, 1)), step=k,
                       velocities=np.zeros((4, 3)), energies={"total": -1.0})


# ------------------------------------------------------------------------------------------------ bad inputs
def make_inputs(root: Path) -> None:
    """The files the bad-input cases name, in ``root``."""
    (root / "a_file").write_text("not a directory\n")
    header = "x,y,z,mx,my,mz\n"
    (root / "ok.csv").write_text(header + "0,0,0.003,0,0,1\n0.006,0,0.003,0,0,1\n")
    (root / "noheader.csv").write_text("0,0,0.003,0,0,1\n0.006,0,0.003,0,0,1\n")
    (root / "intable.csv").write_text(header + "0,0,0.003,1,0,0\n0.006,0,0.001,1,0,0\n")
    (root / "five.csv").write_text("x,y,z,mx,my\n0,0,0,0,0\n")
    (root / "empty.csv").write_text(header)
    (root / "text.csv").write_text(header + "0,0,zero,0,0,1\n")
    (root / "nan.csv").write_text(header + "0,0,nan,0,0,1\n")
    (root / "overlap.csv").write_text(header + "0,0,0.003,0,0,1\n0.001,0,0.003,0,0,1\n")
    (root / "bad.toml").write_text("n = [\n")
    (root / "unknown.toml").write_text("radiuss = 1e-3\n")
    (root / "nested.toml").write_text("[ring]\nn = 5\n")
    (root / "empty_dir").mkdir()
    (root / "not_hdf5").mkdir()
    (root / "not_hdf5" / "trajectory.h5").write_text("plain text\n")
    (root / "zero_frames").mkdir()
    small_trajectory(root / "zero_frames" / "trajectory.h5", n_frames=0)
    (root / "one_frame").mkdir()
    small_trajectory(root / "one_frame" / "trajectory.h5", n_frames=1)
    (root / "truncated").mkdir()
    small_trajectory(root / "truncated" / "trajectory.h5", n_frames=50)
    data = (root / "truncated" / "trajectory.h5").read_bytes()
    (root / "truncated" / "trajectory.h5").write_bytes(data[: len(data) // 2])
    (root / "other_scene").mkdir()
    small_trajectory(root / "other_scene" / "trajectory.h5", n_frames=3)
    write_checkpoint(checkpoint_path(root / "other_scene" / "trajectory.h5"), Checkpoint(
        step=2, frames=3, n_steps=10, report_interval=1, time_s=2e-3, status="running", parameters={},
        command=["run", "ring", "--out", "other_scene"], wall_seconds=0.1, state=b""))
    (root / "random.bin").write_bytes(bytes(range(256)) * 8)               # a binary file, not UTF-8 text
    (root / "far.csv").write_text(header + "1e300,0,0.003,0,0,1\n0.006,0,0.003,0,0,1\n")
    (root / "no_trajectory").mkdir()                    # a checkpoint whose trajectory is gone
    write_checkpoint(checkpoint_path(root / "no_trajectory" / "trajectory.h5"), Checkpoint(
        step=2, frames=3, n_steps=10, report_interval=1, time_s=2e-3, status="running", parameters={},
        command=["run", "ring", "--out", "no_trajectory"], wall_seconds=0.1, state=b""))
    (root / "bad_checkpoint").mkdir()
    small_trajectory(root / "bad_checkpoint" / "trajectory.h5", n_frames=3)
    (root / "bad_checkpoint" / "trajectory.checkpoint").write_bytes(b"{\"format\": \"nope\"}\nxx")


#: (id, argv, what the message must name). Issue 12's list first, then more of every kind.
CASES = [
    # issue 12
    ("out-in-proc", ["run", "ring", "--out", "/proc/x"], "--out"),
    ("reproduce-out-in-proc", ["reproduce", "--quick", "--out", "/proc/x"], "--out"),
    ("out-is-a-file", ["run", "ring", "--out", "a_file"], "--out"),
    ("out-empty", ["run", "ring", "--out", ""], "--out"),
    ("radius-1e300", ["run", "ring", "--radius", "1e300", "--out", "o"], "--radius"),
    ("radius-negative", ["run", "ring", "--radius", "-1e-3", "--out", "o"], "--radius"),
    ("ring-n-100000", ["run", "ring", "--n", "100000", "--out", "o"], "--n"),
    ("analyze-truncated", ["analyze", "truncated"], "truncated or corrupt"),      # half the file (issue 18 too)
    ("analyze-0-frames", ["analyze", "zero_frames"], "DIR"),
    ("remanence-1e6", ["run", "ring", "--remanence", "1e6", "--out", "o"], "--remanence"),
    ("damping-1e6", ["run", "ring", "--damping", "1e6", "--out", "o"], "--damping"),
    ("report-interval-1e9", ["run", "ring", "--report-interval", "1e9", "--out", "o"], "--report-interval"),
    ("dt-1e-15", ["run", "ring", "--dt", "1e-15", "--out", "o"], "--dt"),
    ("column-duration-1e9", ["run", "column", "--n", "5", "--method", "dynamics", "--duration", "1e9", "--out", "o"],
     "--duration"),
    ("csv-without-header", ["run", "spheres", "--input", "noheader.csv", "--out", "o"], "--input"),
    ("spheres-inside-table", ["run", "spheres", "--input", "intable.csv", "--table-friction", "0.3", "--out", "o"],
     "--input"),
    # ring: every option out of range or of the wrong kind
    ("ring-n-3", ["run", "ring", "--n", "3", "--out", "o"], "--n"),
    ("ring-n-fraction", ["run", "ring", "--n", "2.5", "--out", "o"], "--n"),
    ("ring-n-text", ["run", "ring", "--n", "twelve", "--out", "o"], "--n"),
    ("ring-n-negative", ["run", "ring", "--n", "-5", "--out", "o"], "--n"),
    ("ring-amplitude-0", ["run", "ring", "--amplitude", "0", "--out", "o"], "--amplitude"),
    ("ring-amplitude-0.6", ["run", "ring", "--amplitude", "0.6", "--out", "o"], "--amplitude"),
    ("ring-amplitude-nan", ["run", "ring", "--amplitude", "nan", "--out", "o"], "--amplitude"),
    ("ring-periods-0.1", ["run", "ring", "--periods", "0.1", "--out", "o"], "--periods"),
    ("ring-periods-1e4", ["run", "ring", "--periods", "1e4", "--out", "o"], "--periods"),
    ("ring-damping-negative", ["run", "ring", "--damping", "-1", "--out", "o"], "--damping"),
    ("radius-0", ["run", "ring", "--radius", "0", "--out", "o"], "--radius"),
    ("radius-inf", ["run", "ring", "--radius", "inf", "--out", "o"], "--radius"),
    ("radius-2m", ["run", "ring", "--radius", "2", "--out", "o"], "--radius"),
    ("remanence-0", ["run", "ring", "--remanence", "0", "--out", "o"], "--remanence"),
    ("remanence-negative", ["run", "ring", "--remanence", "-1.2", "--out", "o"], "--remanence"),
    ("remanence-3T", ["run", "ring", "--remanence", "3", "--out", "o"], "--remanence"),
    ("density-0", ["run", "ring", "--density", "0", "--out", "o"], "--density"),
    ("density-10", ["run", "ring", "--density", "10", "--out", "o"], "--density"),
    ("density-1e6", ["run", "ring", "--density", "1e6", "--out", "o"], "--density"),
    ("dt-0", ["run", "ring", "--dt", "0", "--out", "o"], "--dt"),
    ("dt-negative", ["run", "ring", "--dt", "-1e-5", "--out", "o"], "--dt"),
    ("dt-2s", ["run", "ring", "--dt", "2", "--out", "o"], "--dt"),
    ("dt-nan", ["run", "ring", "--dt", "nan", "--out", "o"], "--dt"),
    ("dt-1e-11-work", ["run", "ring", "--dt", "1e-11", "--out", "o"], "--periods/--dt"),
    ("dt-above-contact-time", ["run", "ring", "--dt", "2e-5", "--out", "o"], "--dt"),
    ("modes-n-20000", ["modes", "ring", "--n", "20000"], "--n"),
    ("stiffness-n-min-above-n-max", ["stiffness", "--n-min", "100", "--n-max", "50", "--out", "o"], "--n-min"),
    # with a fixed step (--dt auto would adapt it to the contact): a contact too stiff for it
    ("contact-stiffness-unresolved", ["run", "ring", "--contact-stiffness", "1e12", "--dt", "5e-6", "--out", "o"],
     "--contact-stiffness"),
    ("contact-stiffness-0", ["run", "ring", "--contact-stiffness", "0", "--out", "o"], "--contact-stiffness"),
    ("contact-stiffness-negative", ["run", "ring", "--contact-stiffness", "-4e9", "--out", "o"],
     "--contact-stiffness"),
    ("report-interval-0", ["run", "ring", "--report-interval", "0", "--out", "o"], "--report-interval"),
    ("report-interval-negative", ["run", "ring", "--report-interval", "-3", "--out", "o"], "--report-interval"),
    ("report-interval-fraction", ["run", "ring", "--report-interval", "2.5", "--out", "o"], "--report-interval"),
    ("platform-unknown", ["run", "ring", "--platform", "Nope", "--out", "o"], "--platform"),
    ("integrator-unknown", ["run", "ring", "--integrator", "leapfrog", "--out", "o"], "--integrator"),
    ("contact-offset-unknown", ["run", "ring", "--contact-offset", "half", "--out", "o"], "--contact-offset"),
    ("shape-unknown", ["run", "ring", "--shape", "square", "--out", "o"], "--shape"),
    ("checkpoint-interval-negative", ["run", "ring", "--checkpoint-interval", "-1", "--out", "o"],
     "--checkpoint-interval"),
    ("out-missing", ["run", "ring"], "--out"),
    ("out-holds-a-run", ["run", "ring", "--out", "zero_frames"], "--out"),
    ("config-missing", ["run", "ring", "--config", "missing.toml", "--out", "o"], "--config"),
    ("config-not-toml", ["run", "ring", "--config", "bad.toml", "--out", "o"], "--config"),
    ("config-unknown-key", ["run", "ring", "--config", "unknown.toml", "--out", "o"], "radiuss"),
    ("config-nested-table", ["run", "ring", "--config", "nested.toml", "--out", "o"], "--config"),
    ("resume-missing-dir", ["run", "ring", "--resume", "nowhere"], "--resume"),
    ("resume-no-checkpoint", ["run", "ring", "--resume", "zero_frames"], "--resume"),
    ("resume-other-scene", ["run", "spheres", "--resume", "other_scene"], "--resume"),
    ("resume-with-options", ["run", "ring", "--resume", "other_scene", "--n", "5"], "--resume"),
    ("resume-bad-checkpoint", ["run", "ring", "--resume", "bad_checkpoint"], "--resume"),
    ("resume-empty", ["run", "ring", "--resume", ""], "--resume"),
    # spheres
    ("spheres-input-missing", ["run", "spheres", "--input", "missing.csv", "--out", "o"], "--input"),
    ("spheres-five-columns", ["run", "spheres", "--input", "five.csv", "--out", "o"], "--input"),
    ("spheres-no-rows", ["run", "spheres", "--input", "empty.csv", "--out", "o"], "--input"),
    ("spheres-text-cell", ["run", "spheres", "--input", "text.csv", "--out", "o"], "--input"),
    ("spheres-nan-cell", ["run", "spheres", "--input", "nan.csv", "--out", "o"], "--input"),
    ("spheres-duration-0", ["run", "spheres", "--input", "ok.csv", "--duration", "0", "--out", "o"], "--duration"),
    ("spheres-duration-work", ["run", "spheres", "--input", "ok.csv", "--duration", "1e6", "--out", "o"],
     "--duration/--dt"),
    ("spheres-field-nan", ["run", "spheres", "--input", "ok.csv", "--field", "nan", "0", "0", "--out", "o"],
     "--field"),
    ("spheres-field-1kT", ["run", "spheres", "--input", "ok.csv", "--field", "1e3", "0", "0", "--out", "o"],
     "--field"),
    ("spheres-restitution-2", ["run", "spheres", "--input", "ok.csv", "--restitution", "2", "--out", "o"],
     "--restitution"),
    ("spheres-drag-1e9", ["run", "spheres", "--input", "ok.csv", "--drag", "1e9", "--out", "o"], "--drag"),
    ("spheres-table-friction-negative", ["run", "spheres", "--input", "ok.csv", "--table-friction", "-1",
                                          "--out", "o"], "--table-friction"),
    ("spheres-report-interval-long", ["run", "spheres", "--input", "ok.csv", "--report-interval", "100000",
                                       "--out", "o"], "--report-interval"),
    # column and column growth
    ("column-n-1", ["run", "column", "--n", "1", "--out", "o"], "--n"),
    ("column-tilt-1", ["run", "column", "--n", "5", "--tilt", "1", "--out", "o"], "--tilt"),
    ("column-gravity-0", ["run", "column", "--n", "5", "--gravity", "0", "--out", "o"], "--gravity"),
    ("column-drag-1e6", ["run", "column", "--n", "5", "--method", "dynamics", "--drag", "1e6", "--out", "o"],
     "--drag"),
    ("column-method-unknown", ["run", "column", "--n", "5", "--method", "guess", "--out", "o"], "--method"),
    ("column-n-100000", ["run", "column", "--n", "100000", "--out", "o"], "--n"),
    ("growth-start-above-max", ["run", "column-growth", "--start", "10", "--max-n", "5", "--out", "o"], "--start"),
    # analyze
    ("analyze-missing-dir", ["analyze", "nowhere"], "DIR"),
    ("analyze-no-trajectory", ["analyze", "empty_dir"], "DIR"),
    ("analyze-not-hdf5", ["analyze", "not_hdf5"], "not an HDF5 file"),
    ("analyze-1-frame", ["analyze", "one_frame"], "DIR"),
    # issue 18
    ("config-binary", ["run", "ring", "--config", "random.bin", "--out", "o"], "--config"),
    ("cylinder-n-1000000", ["run", "cylinder", "--n", "1000000", "--out", "o"], "--n"),
    ("ring-n-20000-memory", ["run", "ring", "--n", "20000", "--out", "o"], "--n"),
    ("ring-n-1e9-true-minimum", ["run", "ring", "--n", "1e9", "--out", "o"], "[4, "),
    ("confinement-n-1000000", ["run", "confinement", "--n", "1000000", "--out", "o"], "--n"),
    ("buckling-n-1000000", ["buckling", "--n", "1000000", "--json"], "--n"),
    ("cylinder-youngs-modulus-1e30", ["run", "cylinder", "--youngs-modulus", "1e30", "--out", "o"], "--duration/--dt"),
    ("cylinder-duration-1e6", ["run", "cylinder", "--duration", "1e6", "--out", "o/deeper"], "--duration/--dt"),
    ("spheres-x-1e300", ["run", "spheres", "--input", "far.csv", "--out", "o"], "--input"),
    ("spheres-dt-1", ["run", "spheres", "--input", "ok.csv", "--dt", "1", "--out", "o"], "--dt"),
    ("resume-checkpoint-without-trajectory", ["run", "ring", "--resume", "no_trajectory"], "--resume"),
    ("sweep-value-not-a-number", ["sweep", "ring", "--param", "n=abc", "--workers", "0", "--out", "o"], "--n"),
    ("sweep-set-out-of-range", ["sweep", "ring", "--param", "n=8,12", "--set", "periods=-1", "--workers", "0",
                                "--out", "o"], "--periods"),
    ("sweep-one-point-bad", ["sweep", "ring", "--param", "n=3,8", "--workers", "0", "--out", "o"], "n=3"),
    ("sweep-out-is-not-a-parameter", ["sweep", "ring", "--param", "out=a,b", "--workers", "0", "--out", "o"],
     "out"),
    ("sweep-unknown-key", ["sweep", "ring", "--param", "radiuss=1e-3,2e-3", "--workers", "0", "--out", "o"],
     "radiuss"),
    ("sweep-too-many-points", ["sweep", "ring", "--param", "n=4:100000:1", "--out", "o"], "--param"),
    ("sweep-scheduler-unreachable", ["sweep", "ring", "--param", "n=8,12", "--set", "periods=1", "--scheduler",
                                     "tcp://127.0.0.1:1", "--out", "o"], "--scheduler"),
    ("sweep-out-unwritable", ["sweep", "ring", "--param", "n=8,12", "--set", "periods=1", "--workers", "0",
                              "--out", "/proc/x/sw"], "--out"),
    ("sweep-out-is-a-file", ["sweep", "ring", "--param", "n=8", "--set", "periods=1", "--workers", "0",
                             "--out", "a_file"], "--out"),
    ("stiffness-out-unwritable", ["stiffness", "--n-max", "12", "--out", "/proc/x/st"], "--out"),
    ("stiffness-out-is-a-file", ["stiffness", "--n-max", "12", "--out", "a_file"], "--out"),
    ("column-out-unwritable", ["run", "column", "--n", "5", "--out", "/proc/x/c"], "--out"),
    ("spheres-out-unwritable", ["run", "spheres", "--input", "ok.csv", "--out", "/proc/x/s"], "--out"),
    ("confinement-out-unwritable", ["run", "confinement", "--out", "/proc/x/c"], "--out"),
    ("cylinder-out-unwritable", ["run", "cylinder", "--out", "/proc/x/c"], "--out"),
    ("column-growth-out-unwritable", ["run", "column-growth", "--out", "/proc/x/g"], "--out"),
]


def run_case(root: Path, argv):
    """Run one bad input in ``root``: (status, stdout, stderr, whether ``root`` changed)."""
    before = tree(root)
    status, out, err = cli(argv, cwd=root)
    return status, out, err, tree(root) != before


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_inputs")
    make_inputs(root)
    return root


@pytest.fixture(autouse=True)
def _log_directory(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("OMM_MAGNETS_LOG_DIR", str(tmp_path_factory.mktemp("logs")))


def check_refused(status, out, err, changed, parameter):
    lines = err.strip().splitlines()
    assert status == 2, (status, err)
    assert len(lines) == 1, err
    assert parameter in lines[0], lines[0]
    assert "Traceback" not in err and out == ""
    assert not changed, "a refused input wrote or changed a file"


@pytest.mark.parametrize("argv,parameter", [case[1:] for case in CASES], ids=[case[0] for case in CASES])
def test_bad_input_exit_2_one_line_nothing_written(inputs, argv, parameter):
    check_refused(*run_case(inputs, argv), parameter)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(option=st.sampled_from(sorted(PHYSICAL_RANGES)), data=st.data())
def test_generated_out_of_range_values_are_refused(inputs, option, data):
    """Property: any value outside an option's physical range (or not finite) is refused by name."""
    low, high, _ = PHYSICAL_RANGES[option]
    value = data.draw(st.one_of(st.floats(max_value=low, exclude_max=True, allow_nan=False),
                                st.floats(min_value=high, exclude_min=True, allow_nan=False),
                                st.sampled_from([math.nan, math.inf, -math.inf])))
    argv = ["run", "ring", f"--{option.replace('_', '-')}", repr(value), "--out", "o"]
    check_refused(*run_case(inputs, argv), f"--{option}")


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.one_of(st.integers(max_value=3), st.integers(min_value=10**6, max_value=10**12)))
def test_generated_sphere_counts_are_refused(inputs, n):
    check_refused(*run_case(inputs, ["run", "ring", "--n", str(n), "--out", "o"]), "--n")


@pytest.mark.slow          # about a minute before numpy's allocation fails
def test_buckling_n_100000_is_one_line(inputs):
    """``buckling --n 100000`` allocates tens of GiB: one line naming --n, exit 2 (the CLI's memory guard)."""
    check_refused(*run_case(inputs, ["buckling", "--n", "100000"]), "--n")


def test_internal_error_prints_one_line_and_a_log(inputs, monkeypatch, tmp_path):
    import omm_magnets.commands.analyze as analyze

    def broken(directory):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(analyze, "analyze_directory", broken)
    monkeypatch.setenv("OMM_MAGNETS_LOG_DIR", str(tmp_path))
    status, out, err = cli(["analyze", "zero_frames"], cwd=inputs)
    lines = err.strip().splitlines()
    assert status == 1 and len(lines) == 1 and "internal error: ZeroDivisionError: a bug" in lines[0]
    log = Path(lines[0].rsplit("traceback in ", 1)[1].rstrip(")"))
    assert log.parent == tmp_path and "Traceback" in log.read_text() and "ZeroDivisionError" in log.read_text()


# ------------------------------------------------------------------------------------------------ trajectory
def test_a_frame_goes_to_every_dataset_or_to_none(tmp_path, monkeypatch):
    path = tmp_path / "t.h5"
    small_trajectory(path, n_frames=2)
    real_append = tables.EArray.append

    def failing(node, rows):                   # the disk fills up half-way through a frame
        if node.name == "step":
            raise OSError("disk full")
        return real_append(node, rows)

    with MagnetTrajectoryFile(path, "a") as file:
        monkeypatch.setattr(tables.EArray, "append", failing)
        with pytest.raises(OSError):
            file.write(time=1.0, positions=np.zeros((4, 3)), directions=np.tile([0, 0, 1.0], (4, 1)), step=9,
                       velocities=np.zeros((4, 3)), energies={"total": -1.0})
        monkeypatch.undo()
        assert file.n_frames == 2
    assert assert_whole_frames(path) == 2


def test_a_file_cut_off_mid_frame_is_read_and_truncated_to_whole_frames(tmp_path):
    path = tmp_path / "t.h5"
    small_trajectory(path, n_frames=3)
    with tables.open_file(str(path), "a") as handle:             # what SIGINT once left: one more coordinate
        handle.root.coordinates.append(np.zeros((1, 4, 3), dtype=np.float32))
    with MagnetTrajectoryFile(path, "r") as file:
        assert file.n_frames == 3 and file.read().positions.shape[0] == 3
    with MagnetTrajectoryFile(path, "a") as file:
        assert file.n_frames == 3
    assert assert_whole_frames(path) == 3


def test_checkpoint_file_is_atomic_and_checked(tmp_path):
    path = tmp_path / "run.checkpoint"
    chk = Checkpoint(step=5, frames=2, n_steps=10, report_interval=5, time_s=1e-3, status="running",
                     parameters={"a": 1}, command=["run", "ring"], wall_seconds=0.5, state=b"\x00\x01binary\n")
    write_checkpoint(path, chk)
    assert read_checkpoint(path) == chk
    assert [p.name for p in tmp_path.iterdir()] == ["run.checkpoint"]        # no temporary file left
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(Exception, match="truncated"):
        read_checkpoint(path)


# ------------------------------------------------------------------------------------------------ checkpoints
def ring_command(out, periods, platform="Reference", integrator="auto", interval="0.3"):
    return RING + ["--periods", str(periods), "--platform", platform, "--integrator", integrator,
                   "--checkpoint-interval", interval, "--out", str(out)]


def start_run(argv, cwd):
    return subprocess.Popen([sys.executable, "-m", "omm_magnets.cli", *argv], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for(path: Path, process, timeout=240.0):
    clock = time.monotonic()
    while not path.exists():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() - clock < timeout, f"{path} never appeared"
        time.sleep(0.05)


def wait_for_checkpoint(path: Path, process, frames: int, timeout=240.0):
    """Wait until the run's checkpoint (written atomically: whole or not at all) counts ``frames`` frames."""
    clock = time.monotonic()
    while not (path.exists() and read_checkpoint(path).frames >= frames):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() - clock < timeout, f"{path} never reached {frames} frames"
        time.sleep(0.05)


#: ``python -c BLOCKING_RUN STEP FLAG omm-magnets-args...``: the command line with one more OpenMM reporter, last in
#: the list, that at step STEP (after the frame and checkpoint of that step, if it has them) writes FLAG and waits
#: there for the test's SIGKILL: the kill comes at a known step, however fast the machine.
BLOCKING_RUN = """
import sys, time
import openmm.app as app
target, flag = int(sys.argv[1]), sys.argv[2]

class BlockAt:
    def describeNextReport(self, simulation):
        step = simulation.currentStep
        return {"steps": target - step if step < target else 2**62, "periodic": False, "include": []}

    def report(self, simulation, state):
        with open(flag, "w") as stream:
            stream.write(str(simulation.currentStep))
        while True:
            time.sleep(1)

step = app.Simulation.step

def blocking_step(self, steps):
    # only the run's own simulation, the one integrate() gave its trajectory reporter (a scene's relaxation before
    # the run steps a simulation of its own, with no reporters)
    if self.reporters and not any(isinstance(r, BlockAt) for r in self.reporters):
        self.reporters.append(BlockAt())
    return step(self, steps)

app.Simulation.step = blocking_step
from omm_magnets.cli import main
sys.exit(main(sys.argv[3:]))
"""


def kill_at_step(argv, step, cwd, timeout=240.0):
    """Run ``omm-magnets argv`` until it reaches ``step``, SIGKILL it there."""
    flag = Path(cwd) / f".reached-{step}-{time.monotonic_ns()}"
    process = subprocess.Popen([sys.executable, "-c", BLOCKING_RUN, str(step), str(flag), *argv], cwd=cwd,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(flag, process, timeout)
    process.send_signal(signal.SIGKILL)
    process.communicate()
    assert process.returncode == -signal.SIGKILL
    assert int(flag.read_text()) == step
    flag.unlink()


def kill_resume_compare(tmp_path, command, steps, scene="ring"):
    """SIGKILL the run ``command(out)`` at each of ``steps``, resume each, compare with an uninterrupted run bit
    for bit; the checkpoints each kill left behind."""
    whole = tmp_path / "whole"
    status, _, err = cli(command(whole))
    assert status == 0, err
    reference = frames(whole / "trajectory.h5")
    interval = int(np.diff(reference["step"][:2])[0])
    found = []
    for step in steps:
        killed = tmp_path / f"killed-{step}"
        kill_at_step(command(killed), step, tmp_path)
        written = assert_whole_frames(killed / "trajectory.h5")               # whole frames only, readable
        chk = read_checkpoint(killed / "trajectory.checkpoint")
        assert chk.status == "running" and chk.step == step // interval * interval and chk.frames <= written
        status, _, err = cli(["analyze", str(killed)])        # flagged as cut short (or too short to analyse),
        advice = f"resume it with: omm-magnets run {scene} --resume {killed}"     # and how to go on, as run says
        assert status in (0, 2) and advice in err and len(err.strip().splitlines()) == 1, err
        if status == 0:
            assert "did not reach its requested length" in err
            assert json.loads((killed / "summary.json").read_text())["status"]["status"] == "killed"
            (killed / "summary.json").unlink()
        status, _, err = cli(command(killed))                                   # a plain rerun says the same
        assert status == 2 and f"resume it with: omm-magnets run {scene} --resume {killed}" in err
        status, _, err = cli(["run", scene, "--resume", str(killed), "--no-progress"])
        assert status == 0, err
        resumed = frames(killed / "trajectory.h5")
        assert sorted(resumed) == sorted(reference)
        assert np.array_equal(resumed["step"], reference["step"])               # none missing, none twice
        for name in reference:                                                  # bit for bit
            assert np.array_equal(resumed[name], reference[name]), (step, name)
        with MagnetTrajectoryFile(killed / "trajectory.h5", "r") as file:
            assert file.run_status["status"] in ("complete", "stopped_early")
            assert file.run_timing.get("resumed_at_step", 0) == chk.step
        found.append(chk)
    return found


def ring_run(platform="Reference", integrator="auto", periods=2):
    return lambda out: ring_command(out, periods, platform, integrator, interval="0")


def test_sigkill_at_any_step_resumes_bit_for_bit_ring(tmp_path):
    """Killed right after its first frame (step 1), between frames, and on a frame's step: each resumes to the
    uninterrupted run's trajectory bit for bit (kill -9 at any moment after the first frame resumes)."""
    chks = kill_resume_compare(tmp_path, ring_run(), [1, 1234, 5000])
    assert [c.frames for c in chks][0] == 1                     # the first frame's checkpoint


def test_sigkill_at_any_step_resumes_bit_for_bit_cylinder(tmp_path):
    """The cylinder, with its stop rule's history (the stall clock) carried by the checkpoints."""
    def command(out):
        return ["run", "cylinder", "--n", "4", "--straight", "6", "--duration", "0.02", "--report-interval", "20",
                "--platform", "Reference", "--no-pictures", "--no-progress", "--checkpoint-interval", "0",
                "--out", str(out)]
    kill_resume_compare(tmp_path, command, [1, 77, 300], scene="cylinder")


@pytest.mark.slow
@pytest.mark.parametrize("platform,integrator", [("CPU", "auto"), ("Reference", "custom"), ("CPU", "custom")])
def test_sigkill_resume_equals_an_uninterrupted_run_more(tmp_path, platform, integrator):
    kill_resume_compare(tmp_path, ring_run(platform, integrator), [1, 2345])


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_sigint_and_sigterm_stop_cleanly(tmp_path, signum, code):
    out = tmp_path / "run"
    process = start_run(ring_command(out, 12, interval="0"), tmp_path)
    # the ring's analysis fits its frequency: let it record two of the 12 periods (100 frames a period) first
    wait_for_checkpoint(out / "trajectory.checkpoint", process, frames=200)
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert process.returncode == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"by {signal.Signals(signum).name}" in lines[0]
    assert f"resume with: omm-magnets run ring --resume {out}" in lines[0]
    n = assert_whole_frames(out / "trajectory.h5")
    with MagnetTrajectoryFile(out / "trajectory.h5", "r") as file:
        status = file.run_status
    assert status["status"] == "interrupted" and status["message"].startswith(f"interrupted at step {status['step']}")
    chk = read_checkpoint(out / "trajectory.checkpoint")
    assert chk.status == "interrupted" and chk.step == status["step"] and chk.frames == n
    status_, printed, err = cli(["analyze", str(out)])                      # analyze flags the short run
    assert status_ == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert status_ == 0 and summary["status"]["complete"] is False and summary["status"]["status"] == "interrupted"


def test_overwrite_restores_the_old_run_when_the_new_one_fails_early(tmp_path, monkeypatch):
    out = tmp_path / "run"
    status, _, err = cli(ring_command(out, 1))
    assert status == 0, err
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    import omm_magnets.runs.ring as ring
    from omm_magnets.errors import InputError

    def failing(*args, **kwargs):
        raise InputError("--dt: a failure before the first checkpoint")

    monkeypatch.setattr(ring, "integrate", failing)
    status, _, err = cli(ring_command(out, 1) + ["--overwrite"])
    assert status == 2 and "the earlier run is restored" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]           # nothing left aside
    monkeypatch.undo()
    (out / "stale.png").write_text("old picture")
    status, _, err = cli(ring_command(out, 1) + ["--overwrite"])
    assert status == 0, err
    assert not (out / "stale.png").exists()                                # the old run is gone, not mixed in
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_resume_of_a_complete_run_changes_no_frame(tmp_path):
    out = tmp_path / "run"
    status, _, err = cli(ring_command(out, 1))
    assert status == 0, err
    before = frames(out / "trajectory.h5")
    status, _, err = cli(["run", "ring", "--resume", str(out), "--no-progress"])
    assert status == 0, err
    after = frames(out / "trajectory.h5")
    assert all(np.array_equal(before[name], after[name]) for name in before)


# ------------------------------------------------------------------------------------------------ the docs table
def write_table(path=ROOT / "docs" / "robustness.md") -> None:
    """Run every bad-input case and write docs/robustness.md (inputs, exit status, message)."""
    root = Path(tempfile.mkdtemp(prefix="omm-robustness-"))
    try:
        make_inputs(root)
        rows = []
        for name, argv, parameter in CASES:
            status, _, err, changed = run_case(root, argv)
            message = " ".join(err.split()).replace("|", "\\|").replace(str(root), "...")
            rows.append(f"| {name} | `omm-magnets {' '.join(a if a else repr(a) for a in argv)}` | {status} | "
                        f"{'yes' if changed else 'no'} | {message} |")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    text = (ROOT / "docs" / "robustness.md").read_text() if path.exists() else ""
    marker = "<!-- table generated by tests/test_robustness.py: python tests/test_robustness.py -->"
    head = text.split(marker)[0] if marker in text else text
    path.write_text(head + marker + "\n\n| case | input | exit | wrote | message |\n|---|---|---|---|---|\n"
                    + "\n".join(rows) + "\n")


if __name__ == "__main__":
    write_table()


class _CountingStop:
    """A stop rule with history: stops at its ``limit``-th call; sends itself SIGINT at call ``interrupt_at``."""

    def __init__(self, limit, interrupt_at=None):
        self.calls, self.limit, self.interrupt_at = 0, limit, interrupt_at

    def __call__(self, simulation) -> bool:
        self.calls += 1
        if self.calls == self.interrupt_at:
            os.kill(os.getpid(), signal.SIGINT)           # caught by integrate(): a clean stop after this chunk
        return self.calls >= self.limit


def test_api_resume_keeps_the_stop_rules_history(tmp_path):
    """integrate(resume=True) from Python: a stop rule's plain attributes go on from the checkpoint, so the
    resumed run stops at the same step as an uninterrupted one, with the same frames."""
    from omm_magnets.engine import EngineOptions, create_simulation
    from omm_magnets.simulation import RunInterrupted, integrate
    from omm_magnets.systems.ring import RingScene

    def simulation():
        scene = RingScene(8, 3e-3, 1.195, 7500.0, None, "auto", 0.05, 0.0, "mode")
        return create_simulation(scene.build(EngineOptions("Reference")), dt=5e-6)

    whole, parted = tmp_path / "whole.h5", tmp_path / "parted.h5"
    timing = integrate(simulation(), 4000, whole, 100, progress=False, stop=_CountingStop(25))
    assert timing["stopped_early"] and timing["steps"] == 2500
    with pytest.raises(RunInterrupted) as stopped:
        integrate(simulation(), 4000, parted, 100, progress=False, stop=_CountingStop(25, interrupt_at=10))
    assert stopped.value.step == 1000 and stopped.value.exit_code == 130
    timing = integrate(simulation(), 4000, parted, 100, progress=False, stop=_CountingStop(25), resume=True)
    assert timing["stopped_early"] and timing["steps"] == 2500 and timing["resumed_at_step"] == 1000
    a, b = frames(parted), frames(whole)
    assert sorted(a) == sorted(b) and all(np.array_equal(a[name], b[name]) for name in b)


# ------------------------------------------------------------------------------------------------ read-only output
READ_ONLY_COMMANDS = {
    "run": ["run", "spheres", "--input", "ok.csv", "--no-pictures", "--no-progress", "--out", "ro/run"],
    "sweep": ["sweep", "ring", "--param", "n=8", "--set", "periods=1", "--workers", "0", "--no-progress",
              "--out", "ro/sweep"],
    "stiffness": ["stiffness", "--n-max", "12", "--out", "ro/stiffness"],
    "reproduce": ["reproduce", "--quick", "--only", "energetics", "--workers", "0", "--out", "ro/reproduce"],
}


@pytest.mark.parametrize("command", sorted(READ_ONLY_COMMANDS))
def test_read_only_output_is_refused_cleanly(tmp_path, monkeypatch, command):
    """A directory that cannot be written (read-only; root ignores chmod, so the probe file's creation fails as it
    does there): one line naming --out, exit 2, and the directories the command made are gone again."""
    make_inputs(tmp_path)
    import omm_magnets.simulation as simulation

    def read_only(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(simulation.tempfile, "NamedTemporaryFile", read_only)
    status, out, err, changed = run_case(tmp_path, READ_ONLY_COMMANDS[command])
    check_refused(status, out, err, changed, "--out")
    assert "Permission denied" in err


def test_analyze_of_a_read_only_run_says_so(tmp_path, monkeypatch):
    out = tmp_path / "run"
    status, _, err = cli(ring_command(out, 1))
    assert status == 0, err
    (out / "summary.json").unlink()
    before = tree(tmp_path)
    import omm_magnets.commands.analyze as analyze

    def read_only(path, data):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(analyze, "write_json", read_only)
    status, printed, err = cli(["analyze", str(out)])
    assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("omm-magnets analyze: error: DIR: cannot write") and "Permission denied" in err
    assert tree(tmp_path) == before and printed == ""


def test_cylinder_resume_takes_its_state_from_the_checkpoint_without_relaxing_again(tmp_path, monkeypatch):
    """The relaxation of the start belongs to the run's beginning; a resumed run's state is the checkpoint's, so
    relaxing again would be work thrown away. The resumed run must neither relax nor change the frames."""
    from omm_magnets.checkpoint import RunOptions
    from omm_magnets.errors import InputError
    from omm_magnets.runs import cylinder as runs
    from omm_magnets.systems.cylinder import CylinderScene
    scene = CylinderScene(8, straight=6)
    whole, parted = tmp_path / "whole", tmp_path / "parted"
    runs.run_cylinder(scene, whole, duration=0.04, progress=False)
    runs.run_cylinder(scene, parted, duration=0.02, progress=False)      # the first half, then "resumed"
    checkpoint = parted / "trajectory.checkpoint"
    assert checkpoint.exists()

    def relaxed_again(*args, **kwargs):
        raise AssertionError("a resumed run relaxed its start again")

    monkeypatch.setattr(runs, "relaxed_start", relaxed_again)
    with pytest.raises(InputError, match="other parameters|started for"):     # a 20 ms run is not a 40 ms run
        runs.run_cylinder(scene, parted, duration=0.04, progress=False, run_options=RunOptions(resume=parted))
    runs.run_cylinder(scene, parted, duration=0.02, progress=False, run_options=RunOptions(resume=parted))
    a, b = frames(parted / "trajectory.h5"), frames(whole / "trajectory.h5")
    n = len(a["time"])
    assert n > 1 and np.array_equal(a["time"], b["time"][:n])
    assert np.array_equal(a["coordinates"], b["coordinates"][:n])


@pytest.mark.parametrize("value", ["two", "0", "-3", "1025"])
def test_bad_threads_variable_exit_2_one_line_nothing_written(inputs, monkeypatch, value):
    """``$OMM_MAGNETS_THREADS`` is read while the command line is being built (the --threads help names the
    default): a bad value is bad input like any flag's, not an internal error."""
    monkeypatch.setenv("OMM_MAGNETS_THREADS", value)
    check_refused(*run_case(inputs, ["run", "ring", "--out", "threads_env"]), "OMM_MAGNETS_THREADS")
