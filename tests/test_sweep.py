"""Sweeps: the grid, the skip of finished points, a failed point reported while the others go on, Dask."""
from __future__ import annotations

import csv
import importlib.util
import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from omm_magnets.errors import InputError
from omm_magnets.sweep import parse_assignments, parse_values, run_sweep, sweep_points

FAST = {"periods": "1", "no_pictures": "true", "dt": "2e-5", "contact_stiffness": "4.4e6"}


def test_values_ranges_lists_and_errors():
    assert parse_values("8:20:4") == [8, 12, 16, 20]
    assert parse_values("8:19:4") == [8, 12, 16]                 # stop included only when reached
    assert parse_values("2.5e-3,3e-3") == [2.5e-3, 3e-3]
    assert parse_values("0.1:0.3:0.1") == pytest.approx([0.1, 0.2, 0.3])
    assert parse_values("mode,inextensible") == ["mode", "inextensible"]
    for bad in ("8:4:1", "1:2:0", "1:inf:1"):
        with pytest.raises(InputError, match="--param"):
            parse_values(bad)
    with pytest.raises(InputError, match="--set"):
        parse_assignments(["novalue"], "--set")
    assert parse_assignments(["contact-stiffness=1e6"], "--set") == {"contact_stiffness": "1e6"}


def test_grid_is_the_cartesian_product_with_stable_keys():
    points = sweep_points("ring", {"n": [8, 10], "radius": [2.5e-3, 3e-3]}, {"periods": "1"})
    assert len(points) == 4 and len({p.key for p in points}) == 4
    again = sweep_points("ring", {"radius": [2.5e-3, 3e-3], "n": [8, 10]}, {"periods": "1"})
    assert [p.key for p in points] == [p.key for p in again]      # the key depends on values, not on order
    with pytest.raises(InputError, match="--set"):
        sweep_points("ring", {"n": [8]}, {"n": "9"})


def test_unknown_scene_or_option_is_refused_before_running(tmp_path):
    with pytest.raises(InputError, match="no option m"):
        run_sweep("ring", {"m": [8]}, {}, tmp_path, workers=0, progress=False)
    with pytest.raises(InputError, match="unknown scene"):
        run_sweep("rings", {"n": [8]}, {}, tmp_path, workers=0, progress=False)
    assert not (tmp_path / "points").exists()


def test_points_run_skip_and_a_failure_does_not_stop_the_sweep(tmp_path, monkeypatch):
    # bad input is refused before any point runs (test_robustness.py); a failure while running is reported per
    # point: here the ring of 10 "diverges" (a stand-in for a run that fails after its checks), the others run
    import omm_magnets.runs.ring as ring
    from omm_magnets.errors import SimulationDiverged
    real_integrate = ring.integrate

    def failing_for_ten(simulation, *args, **kwargs):
        if simulation.magnet_system.n_spheres == 10:
            raise SimulationDiverged("the integration diverged (a stand-in for the test)")
        return real_integrate(simulation, *args, **kwargs)

    monkeypatch.setattr(ring, "integrate", failing_for_ten)
    with pytest.raises(InputError, match="amplitude"):
        run_sweep("ring", {"n": [8, 10], "amplitude": [0.05, 0.9]}, FAST, tmp_path / "bad", workers=0,
                  progress=False)
    assert not (tmp_path / "bad").exists()
    records = run_sweep("ring", {"n": [8, 9, 10]}, FAST, tmp_path, workers=0, progress=False)
    status = {r["options"]["n"]: r["status"] for r in records}
    assert status == {8: "done", 9: "done", 10: "failed"}
    failed = [r for r in records if r["status"] == "failed"]
    assert all("diverged" in r["error"] for r in failed)
    with open(tmp_path / "sweep.csv") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 3
    done = {int(row["option.n"]): row for row in rows if row["status"] == "done"}
    # the table carries each run's own summary, unchanged
    for n, row in done.items():
        point = next(r for r in records if r["status"] == "done" and r["options"]["n"] == n)
        summary = json.loads((tmp_path / "points" / point["key"] / "summary.json").read_text())
        assert float(row["results.Omega_N2"]) == pytest.approx(summary["results"]["Omega_N2"], rel=1e-12)
    again = run_sweep("ring", {"n": [8, 9]}, FAST, tmp_path, workers=0, progress=False)
    assert [r["status"] for r in again] == ["skipped", "skipped"]


def test_points_fan_out_on_a_local_dask_cluster(tmp_path):
    serial = run_sweep("ring", {"n": [8]}, FAST, tmp_path / "serial", workers=0, progress=False)
    parallel = run_sweep("ring", {"n": [8, 9]}, FAST, tmp_path / "dask", workers=2, progress=False)
    assert [r["status"] for r in parallel] == ["done", "done"]
    serial += run_sweep("ring", {"n": [9]}, FAST, tmp_path / "serial", workers=0, progress=False)
    # the same points give the same summaries in worker processes as one by one here (deterministic integration)
    for one, other in zip(sorted(serial, key=lambda r: r["options"]["n"]), parallel):
        assert one["summary"]["results"] == other["summary"]["results"]


def _wait_for(condition, timeout, what):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)


def test_sweep_on_a_running_scheduler_survives_a_killed_worker(tmp_path):
    """A real `dask scheduler` and two `dask worker` processes on 127.0.0.1; one worker is SIGKILLed mid-sweep.
    The scheduler reruns the lost point on the other worker (seen: the task w0 was running when it died is then
    running on, or held by, w1), every point finishes, no summary is half-written, and a rerun of the finished
    sweep does no work."""
    import dask.distributed as distributed     # declared in [test]: missing, this fails
    # the scheduler and workers of this interpreter's environment (a `dask` found on PATH may be another one's,
    # whose omm_magnets cannot unpickle this one's points)
    if importlib.util.find_spec("dask.__main__") is None:
        pytest.skip("the dask command line is not installed")
    dask = [sys.executable, "-m", "dask"]
    scheduler_file = tmp_path / "scheduler.json"
    common = ["--no-dashboard"]
    processes = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                   "--scheduler-file", str(scheduler_file), *common],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait_for(scheduler_file.exists, 60, "the scheduler file")
        address = json.loads(scheduler_file.read_text())["address"]
        for name in ("w0", "w1"):
            processes.append(subprocess.Popen(
                [*dask, "worker", "--scheduler-file", str(scheduler_file), "--nthreads", "1", "--no-nanny",
                 "--name", name, *common], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        observer = distributed.Client(address, timeout=60)      # watches the scheduler beside the sweep's client
        _wait_for(lambda: len(observer.scheduler_info()["workers"]) == 2, 120, "two workers")
        w0 = next(a for a, info in observer.scheduler_info()["workers"].items() if info["name"] == "w0")
        out = tmp_path / "sweep"
        result = {}
        thread = threading.Thread(target=lambda: result.update(records=run_sweep(
            "ring", {"n": [8, 9, 10, 11]}, FAST, out, scheduler=address, progress=False)))
        thread.start()
        _wait_for(lambda: bool(observer.processing().get(w0)), 180, "a point running on w0")
        lost = set(observer.processing()[w0])             # the point(s) w0 is running when it dies
        processes[1].send_signal(signal.SIGKILL)          # worker w0 dies mid-sweep

        def rerun_elsewhere():
            """Every lost point is running on, or its result held by, a worker other than w0."""
            elsewhere = {k for worker, keys in observer.processing().items() if worker != w0 for k in keys}
            held = {k for k, workers in observer.who_has().items() if set(workers) - {w0}}
            return lost <= elsewhere | held
        rerun_seen = True
        try:
            _wait_for(rerun_elsewhere, 300, "the killed worker's point to run on w1")
        except AssertionError:
            rerun_seen = False
        thread.join(timeout=600)
        observer.close()
        assert lost and rerun_seen, f"w0's point {lost} was not seen running again on w1"
        assert not thread.is_alive()
        records = result["records"]
        # A point that the killed worker had finished (its summary written) but whose result the scheduler had
        # not yet collected is rerun on the other worker, which finds the summary and skips it: whether that
        # happens depends on how fast the point ran before the kill, so both are right. What must hold: every
        # point ends with a whole summary, none failed, none half-written.
        assert all(r["status"] in ("done", "skipped") for r in records), [r["status"] for r in records]
        assert sum(r["status"] == "done" for r in records) >= 1
        for record in records:
            summary = json.loads((out / "points" / record["key"] / "summary.json").read_text())   # whole JSON
            assert summary["results"]["Omega_N2"] == record["summary"]["results"]["Omega_N2"]
        assert not list(out.rglob(".*.partial")) and not list(out.rglob(".summary.json.*"))
        again = run_sweep("ring", {"n": [8, 9, 10, 11]}, FAST, out, scheduler=address, progress=False)
        assert [r["status"] for r in again] == ["skipped"] * 4
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                process.terminate()
        for process in processes:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()


def test_local_workers_share_the_cores_for_the_kernels_threads(tmp_path, monkeypatch):
    # Two local workers on C cores: each point's kernels get C // 2 threads (at least 1), recorded in the run's
    # parameters, instead of every core each (2 C busy threads on C cores, the kernels' workers spinning).
    from omm_magnets.native.platforms import THREADS_VARIABLE, available_cores
    monkeypatch.delenv(THREADS_VARIABLE, raising=False)
    records = run_sweep("ring", {"n": [8]}, FAST, tmp_path / "dask", workers=2, progress=False)
    assert records[0]["status"] == "done"
    assert records[0]["summary"]["parameters"]["threads"] == max(1, available_cores() // 2)
    here = run_sweep("ring", {"n": [8]}, FAST, tmp_path / "here", workers=0, progress=False)
    assert here[0]["summary"]["parameters"]["threads"] == available_cores()     # in this process: every core


def test_threads_variable_sets_the_default_and_is_validated(monkeypatch):
    from omm_magnets.native.platforms import THREADS_VARIABLE, available_cores
    monkeypatch.setenv(THREADS_VARIABLE, "3")
    assert available_cores() == 3
    for bad in ("0", "-1", "two", "1025"):
        monkeypatch.setenv(THREADS_VARIABLE, bad)
        with pytest.raises(InputError, match=THREADS_VARIABLE):
            available_cores()
