"""Issue 27, rules 1-3: a refused command changes no file that existed (every resume and --out refusal, checked by
the SHA-256 of every file before and after); checkpoints are verified (checksum, fields, the trajectory they
belong to) and a damaged or foreign one is refused in one line; every run resumes, column-growth included, bit for
bit against an uninterrupted run after SIGKILL, SIGINT or SIGTERM.

The runs refused here are made once per module (small, Reference platform: about a second each in process).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tables
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from omm_magnets.checkpoint import _canonical, _digest, read_checkpoint
from cli_runner import run_cli as cli
from omm_magnets.trajectory import MagnetTrajectoryFile

REF = ["--platform", "Reference", "--no-progress"]
#: One small run of every scene that checkpoints (column only with --method dynamics), and of ring, spheres and
#: column a second one of other parameters (a foreign checkpoint of the same scene).
SCENES = {
    "ring": ["run", "ring", "--n", "8", "--periods", "1", "--no-pictures", *REF],
    "ring-other": ["run", "ring", "--n", "10", "--periods", "1", "--no-pictures", *REF],
    "cylinder": ["run", "cylinder", "--n", "4", "--straight", "6", "--duration", "0.005", "--report-interval", "20",
                 "--no-pictures", *REF],
    "spheres": ["run", "spheres", "--input", "two.csv", "--duration", "2e-4", "--no-pictures", *REF],
    "spheres-other": ["run", "spheres", "--input", "two-apart.csv", "--duration", "2e-4", "--no-pictures", *REF],
    "column": ["run", "column", "--n", "5", "--method", "dynamics", "--duration", "0.01", *REF],
    "column-other": ["run", "column", "--n", "6", "--method", "dynamics", "--duration", "0.01", *REF],
    "column-growth": ["run", "column-growth", "--start", "3", "--max-n", "5", "--time-per-sphere", "0.1",
                      "--drag", "50", *REF],
    "confinement": ["run", "confinement", "--n", "8", "--compression", "0.1", "--no-pictures", "--no-progress"],
}
TWO_SPHERES = "x,y,z,mx,my,mz\n0,0,0.003,0,0,1\n0.0061,0,0.003,0,0,1\n"
#: The same two spheres further apart: the other run's frames differ from the first frame on (a run of the same
#: input for longer shares the first one's frames bit for bit, and resuming from its checkpoint is right).
TWO_SPHERES_APART = "x,y,z,mx,my,mz\n0,0,0.003,0,0,1\n0.0065,0,0.003,0,0,1\n"


# ------------------------------------------------------------------------------------------------ helpers


def file_hashes(*directories) -> dict:
    """SHA-256 of every file below each of ``directories`` (and every directory's name, so that a file or folder
    made or removed shows too): what a refused command must leave as it was."""
    hashes = {}
    for directory in directories:
        directory = Path(directory)
        for path in sorted(directory.rglob("*")) if directory.is_dir() else []:
            hashes[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "dir"
    return hashes


def assert_refused_unchanged(argv, cwd, watched, says=None):
    """``argv`` in ``cwd`` exits 2 with one line on stderr (no traceback) and every file below ``watched`` (and
    ``cwd`` itself: no folder moved aside) keeps its bytes; the line."""
    before = file_hashes(*watched, cwd)
    status, _, err = cli(argv, cwd)
    lines = err.strip().splitlines()
    assert status == 2, (status, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    if says is not None:
        assert says in lines[0], lines[0]
    after = file_hashes(*watched, cwd)
    changed = sorted(set(before) ^ set(after) | {p for p in before if p in after and before[p] != after[p]})
    assert not changed, f"a refused command changed {changed}: {lines[0]}"
    return lines[0]


@contextlib.contextmanager
def no_growth_animation():
    """column-growth without its growth.gif (most of its time, and no part of what these tests compare: the
    stages and the summary); the file is still made, empty, so the run's outputs are all there."""
    import omm_magnets.runs.column_growth as column_growth
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(column_growth, "animate_trajectory", lambda paths, out, **kwargs: Path(out).write_bytes(b""))
        yield


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``root`` with one finished run of each of :data:`SCENES` in ``root/NAME``."""
    root = tmp_path_factory.mktemp("runs")
    (root / "two.csv").write_text(TWO_SPHERES)
    (root / "two-apart.csv").write_text(TWO_SPHERES_APART)
    with no_growth_animation():
        for name, argv in SCENES.items():
            status, _, err = cli(argv + ["--out", name], root)
            assert status == 0, (name, err)
    return root


@pytest.fixture
def work(runs, tmp_path):
    """A copy of every run in a fresh folder (a case damages its own copy)."""
    for path in runs.iterdir():
        (shutil.copytree if path.is_dir() else shutil.copy)(path, tmp_path / path.name)
    return tmp_path


def the_checkpoint(directory: Path) -> Path:
    """The checkpoint ``--resume DIR`` reads first (the first one found below DIR)."""
    return sorted(directory.rglob("*.checkpoint"))[0]


def rewrite_checkpoint(path: Path, change, checksum: bool) -> None:
    """Edit the JSON line of ``path`` by ``change(meta)``; with ``checksum`` its SHA-256 is made again, as a
    careful hand would (so only the checks of the fields and against the trajectory can refuse it)."""
    line, _, state = path.read_bytes().partition(b"\n")
    meta = json.loads(line)
    change(meta)
    if checksum:
        meta.pop("sha256", None)
        meta["sha256"] = _digest(_canonical(meta), state)
    path.write_bytes(json.dumps(meta).encode() + b"\n" + state)


def flip(path: Path, index: int, mask: int = 0xFF) -> None:
    data = bytearray(path.read_bytes())
    data[index] ^= mask
    path.write_bytes(bytes(data))


def state_offset(path: Path) -> int:
    return path.read_bytes().index(b"\n") + 1


def set_field(name, value):
    return lambda meta: meta.__setitem__(name, value)


def old_format(meta):
    """What format 1 wrote: no checksum, sphere count, scene or frame digest."""
    for key in ("sha256", "n_spheres", "scene", "frame_digest"):
        meta.pop(key, None)
    meta["version"] = 1


def truncate_trajectory(directory: Path) -> None:
    chk = read_checkpoint(the_checkpoint(directory))
    with MagnetTrajectoryFile(the_checkpoint(directory).with_suffix(".h5"), "a") as file:
        file.truncate(chk.frames - 1)


def edit_last_frame(directory: Path) -> None:
    """Change one coordinate of the last frame the checkpoint counts (a trajectory changed since)."""
    chk = read_checkpoint(the_checkpoint(directory))
    with tables.open_file(str(the_checkpoint(directory).with_suffix(".h5")), "a") as handle:
        handle.root.positions[chk.frames - 1, 0, 0] += 1e-9


#: name -> (damage(directory, root), what the refusal says). ``root`` holds the pristine runs, for foreign files.
DAMAGES = {
    "checkpoint-state-byte-flipped": (lambda d, r: flip(the_checkpoint(d), -7), "SHA-256 does not match"),
    "checkpoint-json-byte-flipped": (lambda d, r: flip(the_checkpoint(d), 30, 0x01), None),
    "checkpoint-truncated": (lambda d, r: the_checkpoint(d).write_bytes(the_checkpoint(d).read_bytes()[:-10]),
                             "truncated"),
    "checkpoint-empty": (lambda d, r: the_checkpoint(d).write_bytes(b""), "not an omm-magnets checkpoint"),
    "checkpoint-step-edited": (lambda d, r: rewrite_checkpoint(the_checkpoint(d), set_field("step", 99999999),
                                                               checksum=False), "SHA-256 does not match"),
    "checkpoint-step-edited-checksum-redone": (
        lambda d, r: rewrite_checkpoint(the_checkpoint(d), set_field("step", 99999999), checksum=True),
        "step 99999999 is beyond"),
    "checkpoint-frames-edited-checksum-redone": (
        lambda d, r: rewrite_checkpoint(the_checkpoint(d), set_field("frames", 2), checksum=True), None),
    "checkpoint-step-type-edited-checksum-redone": (
        lambda d, r: rewrite_checkpoint(the_checkpoint(d), set_field("step", "12"), checksum=True),
        "field 'step' must be an integer"),
    "checkpoint-old-format": (lambda d, r: rewrite_checkpoint(the_checkpoint(d), old_format, checksum=False),
                              "older omm-magnets"),
    "checkpoint-missing": (lambda d, r: the_checkpoint(d).unlink(), "--resume"),
    "trajectory-missing": (lambda d, r: the_checkpoint(d).with_suffix(".h5").unlink(), "--resume"),
    "trajectory-fewer-frames": (lambda d, r: truncate_trajectory(d), "fewer than"),
    "trajectory-last-frame-changed": (lambda d, r: edit_last_frame(d), "not the one its checkpoint"),
    "trajectory-not-hdf5": (lambda d, r: the_checkpoint(d).with_suffix(".h5").write_text("text\n"), None),
}
CHECKPOINTED = ("ring", "cylinder", "spheres", "column", "column-growth")
#: The default run refuses every damage of the ring and the column-growth, and these of the other scenes; the slow
#: run all of them everywhere.
DEFAULT_DAMAGES = ("checkpoint-state-byte-flipped", "checkpoint-step-edited-checksum-redone",
                   "trajectory-fewer-frames", "checkpoint-missing")


def damage_cases():
    for scene in CHECKPOINTED:
        for damage in DAMAGES:
            slow = scene not in ("ring", "column-growth") and damage not in DEFAULT_DAMAGES
            yield pytest.param(scene, damage, id=f"{scene}-{damage}", marks=[pytest.mark.slow] if slow else [])


def scene_of(name: str) -> str:
    return SCENES[name][1]


# ------------------------------------------------------------------------------------------------ rule 1 and 2
@pytest.mark.parametrize("name,damage", list(damage_cases()))
def test_a_damaged_run_is_refused_and_nothing_changes(work, name, damage):
    """``run SCENE --resume DIR`` on a damaged checkpoint or trajectory: exit 2, one line, every file as it was.
    On the code before issue 27 the state flip and the edited step were accepted ('run complete', files
    rewritten), and so was a checkpoint with its step edited and its checksum made again."""
    directory = work / name
    harm, says = DAMAGES[damage]
    harm(directory, work)
    assert_refused_unchanged(["run", scene_of(name), "--resume", name, "--no-progress"], work, [directory], says)


FOREIGN = {   # a run's directory -> whose checkpoint (or trajectory) replaces its own
    "ring": "ring-other", "spheres": "spheres-other", "column": "column-other", "cylinder": "ring",
    "confinement": "ring"}


@pytest.mark.parametrize("name", sorted(FOREIGN))
@pytest.mark.parametrize("part", ["checkpoint", "trajectory"])
def test_a_foreign_checkpoint_or_trajectory_is_refused_and_nothing_changes(work, name, part):
    """Another run's checkpoint (or trajectory) in DIR: refused before the trajectory is opened for writing. The
    code before issue 27 cut ring/trajectory.h5 from 101 to 71 frames, then refused ('cannot append a system of
    10 spheres ... which holds 8')."""
    directory, other = work / name, work / FOREIGN[name]
    suffix = ".checkpoint" if part == "checkpoint" else ".h5"
    shutil.copy(other / f"trajectory{suffix}", directory / f"trajectory{suffix}")
    assert_refused_unchanged(["run", scene_of(name), "--resume", name, "--no-progress"], work, [directory])


def test_column_growth_stage_checkpoints_swapped_are_refused(work):
    stages = work / "column-growth" / "stages"
    a, b = stages / "n003.checkpoint", stages / "n004.checkpoint"
    a_bytes = a.read_bytes()
    a.write_bytes(b.read_bytes())
    b.write_bytes(a_bytes)
    assert_refused_unchanged(["run", "column-growth", "--resume", "column-growth", "--no-progress"], work,
                             [work / "column-growth"])


@pytest.mark.parametrize("harm", ["gap", "later-stage-without-checkpoint", "unfinished-earlier-stage"])
def test_column_growth_stages_that_are_not_one_growth_are_refused(work, harm):
    stages = work / "column-growth" / "stages"
    if harm == "gap":
        (stages / "n004.checkpoint").unlink()
    elif harm == "later-stage-without-checkpoint":
        shutil.copy(stages / "n005.h5", stages / "n007.h5")
    else:
        rewrite_checkpoint(stages / "n003.checkpoint", set_field("status", "running"), checksum=True)
    assert_refused_unchanged(["run", "column-growth", "--resume", "column-growth", "--no-progress"], work,
                             [work / "column-growth"], "--resume")


@pytest.mark.parametrize("name", [*CHECKPOINTED, "confinement"])
def test_refusals_beside_a_run_change_nothing(work, name):
    """Every other refusal with a run in DIR: the plain rerun (--out taken), a bad value with --out and with
    --overwrite, options given beside --resume, another scene's --resume, a --resume of what holds no checkpoint
    (confinement) or is not a directory."""
    directory, argv = work / name, SCENES[name]
    scene = scene_of(name)
    assert_refused_unchanged(argv + ["--out", name], work, [directory], "--out")
    bad = ["--radius", "-1"]
    assert_refused_unchanged(argv + bad + ["--out", name], work, [directory], "--radius")
    assert_refused_unchanged(argv + bad + ["--out", name, "--overwrite"], work, [directory], "--radius")
    assert_refused_unchanged(["run", scene, "--resume", name, "--radius", "1e-3"], work, [directory], "--resume")
    other = "ring" if scene != "ring" else "cylinder"
    assert_refused_unchanged(["run", other, "--resume", name], work, [directory], "--resume")
    assert_refused_unchanged(["run", scene, "--resume", f"{name}/summary.json"], work, [directory], "--resume")
    if name == "confinement":
        assert_refused_unchanged(["run", scene, "--resume", name], work, [directory], "no checkpoint")


def test_a_refused_resume_changed_ring_trajectory_before(work):
    """The issue's case, frame counts named: the foreign checkpoint leaves all 101 frames."""
    with MagnetTrajectoryFile(work / "ring" / "trajectory.h5", "r") as file:
        before = file.n_frames
    shutil.copy(work / "ring-other" / "trajectory.checkpoint", work / "ring" / "trajectory.checkpoint")
    line = assert_refused_unchanged(["run", "ring", "--resume", "ring", "--no-progress"], work, [work / "ring"])
    assert "holds 8 spheres, the checkpoint's run 10" in line
    with MagnetTrajectoryFile(work / "ring" / "trajectory.h5", "r") as file:
        assert file.n_frames == before > 50


def test_a_checkpoint_round_trips_with_its_checksum(work):
    """Write, read: the same; the resume of a finished run is accepted (and changes no frame)."""
    path = the_checkpoint(work / "ring")
    chk = read_checkpoint(path)
    assert chk.n_spheres == 8 and chk.scene == "ring" and len(chk.frame_digest) == 64
    assert json.loads(path.read_bytes().partition(b"\n")[0])["version"] == 2
    status, _, err = cli(["run", "ring", "--resume", "ring", "--no-progress"], work)
    assert status == 0, err


def test_the_digest_of_a_frame_just_written_is_the_digest_read_back(tmp_path):
    """frame_digest of the frame a file just wrote (from the rows in memory) equals the one read from disk."""
    from omm_magnets.units import SphereUnits
    rng = np.random.default_rng(1)
    path = tmp_path / "t.h5"
    with MagnetTrajectoryFile(path, "w") as file:
        file.write_header(3, SphereUnits(3e-3, 1.195, 7500.0), {"scene": "test"}, scene="test")
        digests = []
        for k in range(3):
            file.write(time=k * 1e-3, positions=rng.normal(size=(3, 3)), directions=rng.normal(size=(3, 3)),
                       velocities=rng.normal(size=(3, 3)), angular_velocities=rng.normal(size=(3, 3)), step=7 * k,
                       energies={"total": rng.normal(), "dipolar": rng.normal()})
            digests.append(file.frame_digest(k))
    with MagnetTrajectoryFile(path, "r") as file:
        assert [file.frame_digest(k) for k in range(3)] == digests
        assert len(set(digests)) == 3


# ------------------------------------------------------------------------------------------------ hypothesis
JSON_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**63), st.floats(allow_nan=True),
                        st.text(max_size=8), st.lists(st.integers(), max_size=3),
                        st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))
FIELDS = ("step", "frames", "n_steps", "report_interval", "time_s", "status", "parameters", "command",
          "wall_seconds", "extra", "n_spheres", "scene", "frame_digest", "state_bytes", "format", "version")


def damage_strategy():
    return st.one_of(
        st.tuples(st.just("flip"), st.floats(0, 1, exclude_max=True), st.integers(1, 255)),
        st.tuples(st.just("truncate"), st.floats(0, 1, exclude_max=True), st.just(0)),
        st.tuples(st.just("edit"), st.sampled_from(FIELDS), JSON_VALUES),
        st.tuples(st.just("edit-checksum-redone"), st.sampled_from(FIELDS), JSON_VALUES))


def apply_damage(path: Path, damage) -> None:
    kind, where, value = damage
    data = path.read_bytes()
    if kind == "flip":
        flip(path, int(where * len(data)), value)
        (old_line, _, old_state), (new_line, _, new_state) = data.partition(b"\n"), path.read_bytes().partition(b"\n")
        try:               # "1e-05" -> "1E-05" is the same checkpoint: not a damage
            same = new_state == old_state and json.loads(new_line) == json.loads(old_line)
        except ValueError:
            same = False
        assume(not same)
    elif kind == "truncate":
        path.write_bytes(data[:int(where * len(data))])
    else:
        original = json.loads(data.partition(b"\n")[0])
        assume(original.get(where) != value)
        rewrite_checkpoint(path, set_field(where, value), checksum=kind == "edit-checksum-redone")


def check_damage_refused(runs, tmp_path, damage):
    """A damage is refused in one line with nothing changed; only a field edited with its checksum made again
    may pass (the wall seconds, the status of a finished run: what changes no frame), and then the trajectory
    keeps every frame bit for bit."""
    directory = tmp_path / f"case-{time.monotonic_ns()}"
    shutil.copytree(runs / "ring", directory)
    try:
        apply_damage(directory / "trajectory.checkpoint", damage)
        argv = ["run", "ring", "--resume", str(directory), "--no-progress"]
        before = file_hashes(directory)
        status, _, err = cli(argv, tmp_path)
        if status == 0 and damage[0] == "edit-checksum-redone":
            assert frames_of(directory / "trajectory.h5") == frames_of(runs / "ring" / "trajectory.h5")
            return
        assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (damage, status, err)
        assert file_hashes(directory) == before, (damage, err)
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def frames_of(path) -> dict:
    with tables.open_file(str(path)) as handle:
        return {node._v_pathname: node.read().tobytes() for node in handle.walk_nodes("/", "Array")
                if node._v_pathname != "/topology"}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=damage_strategy())
def test_generated_checkpoint_damage_is_refused_and_nothing_changes(runs, tmp_path, damage):
    """Bytes flipped, the file cut, a JSON field set to any JSON value (checksum made again or not): refused in
    one line, nothing changed. Every case of these passed the pre-issue-27 code's checks only where it failed to
    parse; a flipped state byte or an edited field was resumed."""
    check_damage_refused(runs, tmp_path, damage)


@pytest.mark.slow
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=damage_strategy())
def test_generated_checkpoint_damage_is_refused_and_nothing_changes_more(runs, tmp_path, damage):
    check_damage_refused(runs, tmp_path, damage)


# ------------------------------------------------------------------------------------------------ rule 3
GROWTH = SCENES["column-growth"] + ["--checkpoint-interval", "0"]
#: ``python -c BLOCKING_GROWTH STAGE STEP FLAG SIGNAL args...``: omm-magnets with one more reporter on the STAGE-th
#: simulation that steps (1 = the first stage), which at its step STEP (after that step's frame and checkpoint)
#: writes FLAG and waits for the test's SIGKILL (or sends itself SIGINT/SIGTERM and goes on): the stop comes at a
#: known stage and step however fast the machine.
BLOCKING_GROWTH = """
import os, signal, sys, time
import openmm.app as app
stage, target, flag, signum = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
seen = []

class BlockAt:
    def describeNextReport(self, simulation):
        step = simulation.currentStep
        return {"steps": target - step if step < target else 2**62, "periodic": False, "include": []}

    def report(self, simulation, state):
        with open(flag, "w") as stream:
            stream.write(f"{len(seen)} {simulation.currentStep}")
        if signum != signal.SIGKILL:       # a clean stop: integrate() stops after this chunk of steps
            os.kill(os.getpid(), signum)
            return
        while True:
            time.sleep(1)

step = app.Simulation.step

def blocking_step(self, steps):
    if self.reporters and all(self is not s for s in seen):
        seen.append(self)
        if len(seen) == stage:
            self.reporters.append(BlockAt())
    return step(self, steps)

app.Simulation.step = blocking_step
from omm_magnets.cli import main
sys.exit(main(sys.argv[5:]))
"""


def stop_growth_at(argv, stage, step, cwd, signum=signal.SIGKILL, timeout=240.0):
    """Run ``omm-magnets argv`` to step ``step`` of its ``stage``-th stage and stop it there by ``signum``; its
    exit status and stderr."""
    flag = Path(cwd) / f".reached-{stage}-{step}-{time.monotonic_ns()}"
    process = subprocess.Popen([sys.executable, "-c", BLOCKING_GROWTH, str(stage), str(step), str(flag),
                                str(int(signum)), *argv], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    clock = time.monotonic()
    while not flag.exists() or not flag.read_text():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() - clock < timeout, "the growth never reached its stop"
        time.sleep(0.05)
    if signum == signal.SIGKILL:
        process.send_signal(signum)
    _, err = process.communicate(timeout=timeout)
    assert flag.read_text() == f"{stage} {step}"
    flag.unlink()
    return process.returncode, err


def stage_frames(directory: Path) -> dict:
    """Every per-frame dataset of every stage trajectory, by stage file and dataset."""
    data = {}
    for path in sorted((directory / "stages").glob("n*.h5")):
        with tables.open_file(str(path)) as handle:
            for node in handle.walk_nodes("/", "Array"):
                if node._v_pathname not in ("/topology",):
                    data[f"{path.name}:{node._v_pathname}"] = node.read()
    return data


def summary_history(directory: Path) -> list:
    return json.loads((directory / "summary.json").read_text())["history"]


def check_growth_resumes(tmp_path, kills):
    """Stop the growth at each ``(stage, step, signal)`` of ``kills``, resume it, compare every stage with an
    uninterrupted growth bit for bit (and the summary's history)."""
    (tmp_path / "two.csv").write_text(TWO_SPHERES)
    whole = tmp_path / "whole"
    with no_growth_animation():
        status, _, err = cli(GROWTH + ["--out", str(whole)], tmp_path)
    assert status == 0, err
    reference, history = stage_frames(whole), summary_history(whole)
    assert len({key.split(":")[0] for key in reference}) == 3            # three stages: n003, n004, n005
    for stage, step, signum, drop_checkpoint in kills:
        out = tmp_path / f"stopped-{stage}-{step}-{signum}"
        code, err = stop_growth_at(GROWTH + ["--out", str(out)], stage, step, tmp_path, signum)
        if signum == signal.SIGKILL:
            assert code == -signal.SIGKILL
        else:
            assert code == 128 + signum, err
            lines = err.strip().splitlines()
            assert len(lines) == 1 and f"resume with: omm-magnets run column-growth --resume {out}" in lines[0], err
        if drop_checkpoint:        # as if killed after the stage's first frame and before its first checkpoint
            (out / "stages" / f"n{2 + stage:03d}.checkpoint").unlink()
        with no_growth_animation():
            status, _, err = cli(["run", "column-growth", "--resume", str(out), "--no-progress"], tmp_path)
        assert status == 0, (stage, step, err)
        resumed = stage_frames(out)
        assert sorted(resumed) == sorted(reference)
        for key in reference:
            assert np.array_equal(resumed[key], reference[key]), (stage, step, key)
        assert summary_history(out) == history


def test_resume_of_a_finished_growth_writes_no_stage(work):
    """Every stage finished (a growth killed while drawing its pictures): the resume takes each stage's final
    state from its checkpoint and writes none of them again; only the summary and pictures are made anew."""
    stages = work / "column-growth" / "stages"
    before = file_hashes(stages)
    history = summary_history(work / "column-growth")
    (work / "column-growth" / "summary.json").unlink()
    with no_growth_animation():
        status, _, err = cli(["run", "column-growth", "--resume", "column-growth", "--no-progress"], work)
    assert status == 0, err
    assert file_hashes(stages) == before
    assert summary_history(work / "column-growth") == history


def test_column_growth_killed_between_stages_resumes_bit_for_bit(runs, work):
    """Killed after stage 3 finished and before stage 4 began (its files removed from a finished growth): the
    resume restores stage 3 from its checkpoint and runs stages 4 and 5 to the uninterrupted growth's frames."""
    out = work / "column-growth"
    for path in [*(out / "stages").glob("n004.*"), *(out / "stages").glob("n005.*"), out / "summary.json"]:
        path.unlink()
    with no_growth_animation():
        status, _, err = cli(["run", "column-growth", "--resume", "column-growth", "--no-progress"], work)
    assert status == 0, err
    reference, resumed = stage_frames(runs / "column-growth"), stage_frames(out)
    assert sorted(resumed) == sorted(reference) and len(reference) > 0
    for key in reference:
        assert np.array_equal(resumed[key], reference[key]), key
    assert summary_history(out) == summary_history(runs / "column-growth")


def test_column_growth_resumes_bit_for_bit_after_sigkill_and_sigterm(tmp_path):
    """Killed in the middle of the second stage, stopped by SIGTERM in the third: each resumes to the
    uninterrupted growth bit for bit (three stages of 2800 steps, a frame every 56). Before issue 27 every one of
    these refused: 'the checkpoint .../stages/n003.checkpoint records no 'omm-magnets run' command'."""
    check_growth_resumes(tmp_path, [(2, 1400, signal.SIGKILL, False), (3, 560, signal.SIGTERM, False)])


@pytest.mark.slow
def test_column_growth_resumes_bit_for_bit_more(tmp_path):
    """More stops: right after the first frame; at the last step of a stage (its checkpoint still says
    'running'); a stage killed after its first frame and before its first checkpoint (its trajectory without a
    checkpoint: it starts again); SIGINT; SIGTERM in the first stage."""
    check_growth_resumes(tmp_path, [(1, 1, signal.SIGKILL, False), (1, 56 * 50, signal.SIGKILL, False),
                                    (2, 1, signal.SIGKILL, True), (3, 56 * 50, signal.SIGKILL, False),
                                    (2, 57, signal.SIGINT, False), (1, 1234, signal.SIGTERM, False)])
