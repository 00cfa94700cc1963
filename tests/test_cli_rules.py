"""Issue 27, deliverables 4-7: one test per listed failure, each of which failed on the code before the issue
(an internal error, a hang, a wrong name or a silent acceptance; the docstrings say what it did).

Rules: nothing runs silently (estimates before long jobs, streams refused as input, a scheduler that is not Dask
refused within its timeout); memory and size errors name the parameter the user gave; no input reaches an
internal error; inputs are not dropped or misnamed; absurd values are refused or warned about with a reason.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from omm_magnets import cli
from omm_magnets.cli import main
from cli_runner import run_cli as run

ROOT = Path(__file__).resolve().parents[1]
RING = ["run", "ring", "--n", "8", "--periods", "1", "--no-pictures", "--no-progress"]


def refused(result, names):
    """Exit 2, one line on stderr naming ``names``, no traceback."""
    status, out, err = result
    lines = err.strip().splitlines()
    assert status == 2, (status, err)
    assert len(lines) == 1, err
    assert names in lines[0], lines[0]
    assert "Traceback" not in err and "internal error" not in err
    return lines[0]


def files(directory: Path) -> dict:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.fixture(autouse=True)
def _logs(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("OMM_MAGNETS_LOG_DIR", str(tmp_path_factory.mktemp("logs")))


# ------------------------------------------------------------------------------------------ internal errors
def test_threads_variable_of_a_superscript_digit_is_refused(monkeypatch, tmp_path):
    """Was a traceback: '²'.isdigit() is True and int('²') fails."""
    monkeypatch.setenv("OMM_MAGNETS_THREADS", "²")
    refused(run(RING + ["--out", "o"], cwd=tmp_path), "OMM_MAGNETS_THREADS")


@pytest.mark.parametrize("values,names", [("n=8:x:4", "--param n=8:x:4"), ("n=0:1e15:1", "--param n=0:1e15:1")])
def test_sweep_ranges_are_refused_naming_the_range(tmp_path, values, names):
    """n=8:x:4 was an internal error (ValueError); n=0:1e15:1 a memory blow-up advising --n, which sweep lacks."""
    line = refused(run(["sweep", "ring", "--param", values, "--out", "s"], cwd=tmp_path), names)
    assert "(--n)" not in line
    assert not (tmp_path / "s").exists()


def test_a_300_character_out_name_is_refused(tmp_path):
    """Was an internal error: OSError File name too long, from deep inside the run."""
    refused(run(RING + ["--out", "a" * 300], cwd=tmp_path), "--out")


@pytest.mark.parametrize("option", ["--resume", "--config"])
def test_a_name_too_long_for_the_file_system_given_to_resume_or_config_is_refused(tmp_path, option):
    """Read before the command is parsed, these two paths reached pathlib's OSError (ENAMETOOLONG) as a traceback
    (found by the slow fuzzer: ``run column-growth --resume=`` 130 x 'é', 260 bytes)."""
    name = str(tmp_path / ("é" * 130))
    line = refused(run(["run", "column-growth", f"{option}={name}"]), option)
    assert "File name too long" in line


def test_a_csv_velocity_of_1e300_is_refused(tmp_path):
    """Was an internal error: OverflowError in the impact-overlap rule of --dt auto."""
    (tmp_path / "fast.csv").write_text("x,y,z,mx,my,mz,vx,vy,vz\n0,0,0,1,0,0,1e300,0,0\n0.006,0,0,1,0,0,0,0,0\n")
    refused(run(["run", "spheres", "--input", "fast.csv", "--out", "o"], cwd=tmp_path), "--input")
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def ring_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("ring_run")
    status, _, err = run(RING + ["--out", str(root / "run")])
    assert status == 0, err
    return root / "run"


@pytest.mark.parametrize("attribute,value", [("scene", "column"), ("scene", "nope"), ("parameters", "{"),
                                             ("parameters", "[]"), ("parameters", '{"a": 1}')])
def test_analyze_after_an_edited_header_attribute_is_refused(ring_run, tmp_path, attribute, value):
    """Was an internal error (KeyError, JSONDecodeError, AttributeError) for an edited 'scene' or 'parameters'."""
    import shutil
    import tables
    copy = tmp_path / "edited"
    shutil.copytree(ring_run, copy)
    with tables.open_file(str(copy / "trajectory.h5"), "a") as handle:
        setattr(handle.root._v_attrs, attribute, value)
    before = files(copy)
    refused(run(["analyze", str(copy)]), "DIR")
    assert files(copy) == before


def test_rerunning_a_sweep_after_a_truncated_summary_reruns_that_point(tmp_path):
    """Was an internal error: JSONDecodeError reading the truncated summary.json of a finished point."""
    argv = ["sweep", "ring", "--param", "n=8", "--set", "periods=1", "--set", "no_pictures=true", "--workers", "0",
            "--no-progress", "--out", "s"]
    assert run(argv, cwd=tmp_path)[0] == 0
    summary = next((tmp_path / "s" / "points").glob("*/summary.json"))
    summary.write_text(summary.read_text()[:30])
    status, out, err = run(argv, cwd=tmp_path)
    assert status == 0, err
    assert json.loads(summary.read_text())["results"]["Omega_N2"] > 0       # rerun, whole again
    assert "done" in out and "skipped" not in out


def test_stiffness_json_into_a_closed_pipe_is_quiet(tmp_path):
    """Was a BrokenPipeError traceback: ``stiffness ... --json | true``."""
    command = [sys.executable, "-m", "omm_magnets.cli", "stiffness", "--n-max", "12", "--json", "--out", "o"]
    result = subprocess.run(" ".join(command) + " | true", shell=True, cwd=tmp_path, capture_output=True,
                            text=True, timeout=300)
    assert "Traceback" not in result.stderr and "BrokenPipe" not in result.stderr, result.stderr


def test_an_internal_error_with_a_log_directory_that_is_not_there(monkeypatch, tmp_path):
    """Was a crash of the handler itself: FileNotFoundError making the log in $OMM_MAGNETS_LOG_DIR."""
    import omm_magnets.commands.analyze as analyze

    def broken(directory):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(analyze, "analyze_directory", broken)
    monkeypatch.setenv("OMM_MAGNETS_LOG_DIR", str(tmp_path / "nowhere" / "at all"))
    status, out, err = run(["analyze", str(tmp_path)])
    lines = err.strip().splitlines()
    assert status == 1 and len(lines) == 1, err
    assert "internal error: ZeroDivisionError: a bug" in lines[0] and "OMM_MAGNETS_LOG_DIR" in lines[0]
    log = Path(lines[0].split("traceback in ", 1)[1].split(";", 1)[0].rstrip(")"))
    assert "ZeroDivisionError" in log.read_text()


def test_the_documented_minimum_ring_of_4_runs(tmp_path):
    """Was an internal error: IndexError in the mode shape (at N = 4 the n = 2 mode is single, not a pair)."""
    status, out, err = run(["run", "ring", "--n", "4", "--no-pictures", "--no-progress", "--out", "r4"], cwd=tmp_path)
    assert status == 0, err
    summary = json.loads((tmp_path / "r4" / "summary.json").read_text())
    # the simulated frequency within 1 % of the exact modes' at N = 4 (the pinch shift -0.24 eps^2 = -0.06 % and
    # the contact compliance are far below it; measured -0.17 %)
    assert abs(summary["results"]["relative_difference_modes"]) < 0.01


# ------------------------------------------------------------------------------------------ nothing silent
def test_a_fifo_or_a_device_as_input_is_refused(tmp_path):
    """A FIFO blocked forever; /dev/zero filled the memory (then advised --n, which spheres lacks)."""
    os.mkfifo(tmp_path / "fifo")
    for path in ("fifo", "/dev/zero"):
        line = refused(run(["run", "spheres", "--input", path, "--out", "o"], cwd=tmp_path), "--input")
        assert "--n" not in line
        refused(run(["run", "ring", "--config", path, "--out", "o"], cwd=tmp_path), "--config")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv,option", [(["run", "ring", "--n", "4000", "--out", "o"], "--n"),
                                         (["buckling", "--n", "400", "--check-minimisation"], "--n"),
                                         (["stiffness", "--n-max", "20000", "--out", "o"], "--n-max"),
                                         (["bench", "ring", "--n", "200", "--steps", "1e8"], "--steps"),
                                         (["bench", "ring", "--n", "2000"], "--n")])
def test_jobs_beyond_the_limit_are_refused_with_their_estimate(tmp_path, argv, option):
    """``run ring --n 4000`` ran silently for minutes (its normal modes are a dense O(N^3) problem),
    ``buckling --n 300 --check-minimisation`` likewise: now refused at once with the estimate, naming the option."""
    start = time.monotonic()
    line = refused(run(argv, cwd=tmp_path), option)
    assert "estimated at" in line and "--force" in line
    assert time.monotonic() - start < 60            # not a timing of the machine: the refusal comes before the work


@pytest.mark.parametrize("argv", [["bench", "ring", "--n", "2000", "--force"],
                                  ["run", "ring", "--n", "2000", "--force", "--out", "o"]])
def test_a_forced_long_job_checked_with_validate_only_stops_after_its_estimate(tmp_path, argv):
    """``bench ring --force --n 7500`` under the fuzzer's ``validate_only`` solved the ring's normal modes (its
    pinched start; 23.6 h at N = 2000 on the cost model) and hung: bench's estimate had left the modes out. The
    estimate now counts them, and a checked-only command stops where its announced work would start."""
    old = os.getcwd()
    os.chdir(tmp_path)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            status = main(argv, validate_only=True)
    finally:
        os.chdir(old)
    assert status == 0
    assert err.getvalue().startswith("estimate: the normal modes of the ring of N = 2000")
    assert list(tmp_path.iterdir()) == []                 # nothing written


@pytest.mark.parametrize("argv, what", [
    (["energy", "helix", "--n", "7500"], "estimate: the infinite helix of 7500 spheres a turn: about"),
    (["energy", "lattice", "--n", "150"], "estimate: the 150 x 150 sheet's pair sums: about"),
    (["modes", "ring", "--n", "2000"], "estimate: the normal modes of the ring of N = 2000: about")])
def test_energy_and_modes_print_their_estimate_before_minutes_of_work(tmp_path, argv, what):
    """``energy helix --n 7500`` summed for over 120 s without a word (the slow fuzzer's hang), as did large
    ``energy lattice`` and ``modes ring``: each now prints its estimate first (checked with validate_only, which
    stops there)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main(argv, validate_only=True)
    assert status == 0 and err.getvalue().startswith(what)


def test_energy_beyond_the_limit_is_refused_and_openmm_of_an_infinite_structure_before_the_sums():
    line = refused(run(["energy", "helix", "--n", "200000"]), "--n")
    assert "estimated at" in line and "--force" in line
    refused(run(["energy", "helix", "--n", "7500", "--openmm"]), "--openmm")
    refused(run(["energy", "lattice", "--n", "300"]), "--n")               # 181 GB of pair separations


@pytest.mark.parametrize("argv, option", [(["energy", "chain", "--radius=1e300"], "--radius"),
                                          (["energy", "ring", "--n", "8", "--remanence", "1e300"], "--remanence"),
                                          (["modes", "ring", "--n", "8", "--density", "1e300"], "--density"),
                                          (["modes", "ring", "--n", "8", "--contact", "hertz",
                                            "--contact-stiffness", "1e300"], "--contact-stiffness")])
def test_energy_and_modes_take_the_physical_ranges_of_every_other_command(argv, option):
    """``energy --radius 1e300`` overflowed E0 = B^2 a^3 / mu0 (an internal error, found by the slow fuzzer) and
    ``modes --contact-stiffness 1e300`` printed modes of 1e140: both now refuse outside the shared ranges."""
    refused(run(argv), option)


def test_buckling_300_with_minimisation_prints_its_estimate_before_the_work(monkeypatch):
    """Ran for hours without a word; now its estimate (11 h on this machine's cost model, under the 12 h limit)
    comes first. The work itself is replaced by a refusal here, so that the test stops where the work would start."""
    import omm_magnets.commands.buckling as buckling
    from omm_magnets.errors import InputError

    def started(n):
        raise InputError("--n: the work started")

    monkeypatch.setattr(buckling, "critical_g", started)
    status, out, err = run(["buckling", "--n", "300", "--check-minimisation"])
    lines = err.strip().splitlines()
    assert status == 2 and lines[-1].endswith("--n: the work started")
    assert lines[0].startswith("estimate: the buckling threshold of N = 300 with its check by minimisation: about")


def test_a_job_over_a_minute_prints_its_estimate_first(monkeypatch, tmp_path):
    from omm_magnets import validation
    monkeypatch.setattr(validation, "ANNOUNCE_SECONDS", 0.0)         # every job is "long"
    status, out, err = run(RING + ["--out", "o"], cwd=tmp_path, validate_only=True)
    assert status == 0 and "estimate: the normal modes of the ring of N = 8: about" in err


def test_a_quiet_command_says_what_it_is_doing(monkeypatch):
    """A command that prints nothing says what it is working on (on a terminal) after QUIET_SECONDS."""
    release = threading.Event()

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    def slow(args):
        release.wait(30)
        return 0

    monkeypatch.setattr(cli, "QUIET_SECONDS", 0.05)
    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    energy = next(a for a in parser._actions if hasattr(a, "choices") and a.choices and "energy" in a.choices)
    energy.choices["energy"].set_defaults(func=slow)
    err = Terminal()
    with contextlib.redirect_stderr(err):
        worker = threading.Thread(target=lambda: main(["energy", "ring", "--n", "3"]))
        worker.start()
        for _ in range(600):                          # until the notice is written (no timing asserted)
            if "working on" in err.getvalue():
                break
            time.sleep(0.05)
        release.set()
        worker.join(30)
    assert "omm-magnets energy: working on: omm-magnets energy ring --n 3" in err.getvalue()


def _server(reply: bytes | None):
    """A TCP server on localhost that sends ``reply`` on connect (None: nothing) and holds the connection."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(4)
    held = []

    def serve():
        while True:
            try:
                connection, _ = listener.accept()
            except OSError:
                return
            held.append(connection)
            if reply:
                connection.sendall(reply)
    threading.Thread(target=serve, daemon=True).start()
    return listener, f"tcp://127.0.0.1:{listener.getsockname()[1]}"


@pytest.mark.parametrize("reply", [None, b"SSH-2.0-OpenSSH_9.6\r\n", b"HTTP/1.1 400 Bad Request\r\n\r\n"])
def test_a_scheduler_address_that_is_not_dask_is_refused_within_its_timeout(monkeypatch, tmp_path, reply):
    """Took 120 s despite the stated 10 s (a server that sends nothing), or failed with 'Unable to allocate
    3.07 EiB' (a banner read as a frame length)."""
    from omm_magnets import sweep
    monkeypatch.setattr(sweep, "SCHEDULER_TIMEOUT", 2)
    listener, address = _server(reply)
    try:
        start = time.monotonic()
        line = refused(run(["sweep", "ring", "--param", "n=8", "--scheduler", address, "--out", "s"],
                           cwd=tmp_path), "--scheduler")
        elapsed = time.monotonic() - start
    finally:
        listener.close()
    assert "EiB" not in line and "Dask" in line
    assert elapsed < 60                               # bounded by the 2 s timeout, with room for a loaded machine
    assert not (tmp_path / "s").exists()


def test_a_real_dask_scheduler_passes_the_probe():
    distributed = pytest.importorskip("distributed")
    from omm_magnets.sweep import probe_scheduler
    with distributed.LocalCluster(n_workers=0, processes=True, dashboard_address=None) as cluster:
        probe_scheduler(cluster.scheduler_address, timeout=30)


# ------------------------------------------------------------------------------------------ names and drops
def test_memory_errors_name_the_commands_own_size_option():
    """Advised 'reduce the number of spheres (--n)' to commands without --n."""
    import argparse
    assert cli._size_advice(argparse.Namespace(input="x.csv")) == "reduce --input"
    assert cli._size_advice(argparse.Namespace(param=["n=1:2:1"])) == "reduce --param"
    assert "--n" not in cli._size_advice(argparse.Namespace(out="o"))


def test_repeated_config_files_merge_in_order_and_a_missing_one_is_refused(tmp_path, monkeypatch):
    """A repeated --config silently kept only the last file, even a missing one."""
    (tmp_path / "a.toml").write_text("n = 8\nperiods = 2\n")
    (tmp_path / "b.toml").write_text("periods = 1\n")
    monkeypatch.chdir(tmp_path)
    argv = cli.expand_config(["run", "ring", "--config", "a.toml", "--config", "b.toml", "--out", "o"])
    parsed = cli.build_parser().parse_args(argv)
    assert parsed.n == 8 and parsed.periods == 1
    refused(run(["run", "ring", "--config", "a.toml", "--config", "missing.toml", "--out", "o"], cwd=tmp_path),
            "missing.toml")


def test_a_packaged_scene_file_is_found_by_name_from_any_folder(tmp_path):
    """``--config systems/ring.toml`` worked only from the repository root."""
    argv = cli.expand_config(["run", "ring", "--config", "ring", "--out", "o"])
    assert "--config" not in argv and "--n" in argv


def test_a_toml_list_value_names_the_key_and_the_file(tmp_path):
    """Said 'unrecognized arguments: 20' without the key or the file."""
    (tmp_path / "list.toml").write_text("n = [12, 20]\n")
    line = refused(run(["run", "ring", "--config", "list.toml", "--out", "o"], cwd=tmp_path), "list.toml")
    assert " n " in line


def test_confinement_step_below_the_perturbation_names_step(tmp_path):
    """Blamed 'perturbation' for --step 1e-9."""
    line = refused(run(["run", "confinement", "--step", "1e-9", "--out", "o"], cwd=tmp_path), "--step")
    assert not line.split("error: ", 1)[1].startswith("perturbation")


def test_divergence_advice_names_only_the_commands_options():
    """Advised --contact-stiffness to run cylinder and run column, which have no such option."""
    parser = cli.build_parser()
    for scene in ("cylinder", "column"):
        advice = cli.divergence_advice(cli._options_of(parser, ["run", scene, "--out", "o"]))
        assert "--contact-stiffness" not in advice and "--dt" in advice
    assert "--contact-stiffness" in cli.divergence_advice(cli._options_of(parser, ["run", "ring", "--out", "o"]))


# ------------------------------------------------------------------------------------------ absurd values
def test_column_with_absurd_gravity_warns_that_its_verdict_contradicts_linear_stability(tmp_path):
    """Printed 'stands (linear stability: buckles)' without a word."""
    status, out, err = run(["run", "column", "--n", "5", "--gravity", "1e9", "--no-pictures", "--no-progress",
                            "--out", "c"], cwd=tmp_path)
    assert status == 0, err
    assert "warning" in err and "linear stability" in err


def test_column_growth_with_a_stage_shorter_than_its_samples_is_refused(tmp_path):
    """Silently ran 1.77e-3 s a stage for --time-per-sphere 1e-12."""
    refused(run(["run", "column-growth", "--time-per-sphere", "1e-12", "--out", "g"], cwd=tmp_path),
            "--time-per-sphere")


# ------------------------------------------------------------------------------------------ README's promises
@pytest.mark.parametrize("scene", ["column", "column-growth"])
def test_no_pictures_is_accepted_by_every_scene_that_draws(scene, tmp_path):
    """Was refused ('unrecognized arguments') by run column and run column-growth."""
    assert run(["run", scene, "--n", "5", "--no-pictures", "--out", "o"] if scene == "column" else
               ["run", scene, "--no-pictures", "--out", "o"], cwd=tmp_path, validate_only=True)[0] == 0


def test_bench_takes_the_dt_auto_its_help_offers():
    """bench --help offered --dt auto and bench refused it."""
    status, out, err = run(["bench", "ring", "--n", "8", "--dt", "auto", "--steps", "10", "--warmup", "0",
                            "--repeats", "1", "--json"])
    assert status == 0, err
    result = json.loads(out)
    assert result["dt_s"] > 0 and "dt_rule" in result


def test_the_sweep_says_how_it_runs_its_points(tmp_path, monkeypatch):
    """Without Dask the sweep ran one point at a time silently (and the report header recorded --workers 2)."""
    import builtins
    from omm_magnets.sweep import execution_mode
    assert "2 local Dask worker processes" in execution_mode(None, 2)
    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name.startswith(("dask", "distributed")):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    mode = execution_mode(None, 2)
    assert "one point at a time" in mode and "not installed" in mode and "--workers 2" in mode
