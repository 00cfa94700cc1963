"""No input reaches an internal error (issue 27, deliverable 6): a property-based fuzzer of the command line.

Every command, subcommand and option is read from the parser itself (:func:`omm_magnets.cli.build_parser`), so a
command added later is fuzzed too. Each generated case is a command line (options drawn from the command's own,
each with a plausible value or a hostile one), an environment (the variables the package reads) and a working
directory of inputs, damaged and hand-edited (CSV, TOML, HDF5 trajectories, summary.json and point.json). It is
run in this process through ``main(argv, validate_only=True)``: ``run``, ``sweep``, ``reproduce``, ``stiffness``,
``bench`` and ``analyze`` check everything and stop where they would start the work or write (so a case costs a
fraction of a second; a command that does heavy work should honour ``validate_only`` likewise, by raising
:class:`omm_magnets.checkpoint.Validated` where its work starts). Each case must end in

- a clean refusal: exit 2, one line on stderr that names the input (an option, a positional, a variable or a file),
  nothing on stdout, no traceback, and no file of the working directory changed; or
- a clean run: exit 0, no traceback.

The default run draws 120 cases (deterministic: ``derandomize``), the slow one 2,000 (deterministic too unless
``OMM_MAGNETS_FUZZ_RANDOM=1``).
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import shutil
import signal
from pathlib import Path

import pytest
import tables
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omm_magnets.cli import build_parser, main

#: Variables the package reads (omm_magnets.native.platforms, omm_magnets.native, omm_magnets.native.build,
#: omm_magnets.cli), with values to try: good ones, unset ("") and hostile ones.
ENVIRONMENT = {
    "OMM_MAGNETS_THREADS": ["", "1", "2", "0", "-1", "²", "٣", "1e3", "99999", " 2 ", "x", "1.5"],
    "OMM_MAGNETS_SIMD": ["", "avx2", "portable", "avx9", "AVX2", "²", " "],
    "OMM_MAGNETS_LOG_DIR": ["", "/nonexistent/logs", "a_file", "empty_dir", "\udcff"],
    # read when the plugin is first built and loaded; the fixture loads it first, so here it must only not break
    "OMM_MAGNETS_CACHE": ["", "/nonexistent/cache"],
    "OMM_MAGNETS_NO_AVX512": ["", "1"],
}

#: Values of any option: plausible numbers and words first, then hostile ones.
PLAUSIBLE = ["4", "5", "8", "12", "1", "2", "3", "0.5", "0.05", "1e-3", "3e-3", "2.5e-3", "1.195", "7500", "9.81",
             "5e-6", "2e-6", "0.3", "auto", "none", "10"]
HOSTILE = ["0", "-1", "-0", "1e300", "-1e300", "1e-300", "nan", "inf", "-inf", "²", "٣", "1_0", "0x10", "", " ",
           "x", "1:2:3", "a" * 300, "1e15", "99999999999999999999", "-", "true", "[]", "1,2", "\udcff", "é" * 130,
           "/dev/zero", "fifo", "empty_dir", "a_file"]

#: Values by the option's destination (what the option names), beside PLAUSIBLE and HOSTILE.
BY_DEST = {
    "out": ["o", "sub/o2", "a_file", "empty_dir", "a" * 300, "/proc/x", "", "ring_run"],
    "input": ["ok.csv", "fast.csv", "spin.csv", "noheader.csv", "binary.csv", "empty.csv", "nan.csv", "fifo",
              "/dev/zero", "missing.csv", "empty_dir"],
    "config": ["ring", "cylinder", "ok.toml", "list.toml", "unknown.toml", "bad.toml", "nested.toml",
               "binary.toml", "missing.toml", "fifo", "/dev/zero", "empty_dir"],
    "resume": ["ring_run", "empty_dir", "missing_dir", "a_file", "edited_scene"],
    "directory": ["ring_run", "edited_scene", "edited_parameters", "parameters_not_object", "parameters_no_scene",
                  "edited_n", "truncated_h5", "not_hdf5", "empty_dir", "missing_dir", "a_file", "sweep_damaged"],
    "param": ["n=8", "n=8,12", "n=8:x:4", "n=0:1e15:1", "radius=1e-3", "periods=1", "x=1", "n", "=3", "n=",
              "out=3", "n=4:4:1", "n=1e300:1e301:1", "n=²"],
    "set": ["periods=1", "no_pictures=true", "n=8", "bogus=1", "periods=x", "force=true", "n=a"],
    "scheduler": ["tcp://127.0.0.1:1", "tcp://127.0.0.1:99999", "nonsense", "tcp://[::1]:x", "tcp://:"],
}


# ------------------------------------------------------------------------------------------------ the parser
def leaf_commands(parser=None, prefix=()) -> dict:
    """Command words (``("run", "ring")``) -> their parser, for every command the parser knows."""
    parser = parser or build_parser()
    found = {}
    subparsers = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subparsers:
        return {prefix: parser}
    seen = set()
    for name, sub in subparsers[0].choices.items():
        if id(sub) in seen:                       # an alias
            continue
        seen.add(id(sub))
        found.update(leaf_commands(sub, prefix + (name,)))
    return found


LEAVES = leaf_commands()
NAMES = sorted(LEAVES)


def _values_for(action) -> list:
    """Plausible values of ``action``: its choices, its default (often, so that runs get past the parser), the
    values of its kind (BY_DEST) and numbers."""
    if action.choices is not None and not isinstance(action, argparse._SubParsersAction):
        return [str(c) for c in action.choices] * 3 + ["nope", ""]
    default = action.default
    defaults = [str(default)] * 6 if isinstance(default, (int, float, str, Path)) and \
        not isinstance(default, bool) and default != argparse.SUPPRESS else []
    return defaults + BY_DEST.get(action.dest, []) + PLAUSIBLE


def draw_argv(data, words) -> list:
    """A command line of ``words`` with some of its options, each given a drawn value."""
    parser = LEAVES[words]
    argv = list(words)
    actions = [a for a in parser._actions if not isinstance(a, (argparse._HelpAction, argparse._VersionAction))]
    positionals = [a for a in actions if not a.option_strings]
    optionals = [a for a in actions if a.option_strings]
    for action in positionals:
        if data.draw(st.integers(0, 9), label="positional") > 0:
            argv.append(_draw_value(data, action))
    required = [a for a in optionals if a.required]
    for group in parser._mutually_exclusive_groups:          # (--out DIR | --resume DIR): one of them, mostly --out
        if group.required and group._group_actions:
            members = group._group_actions
            required.append(data.draw(st.sampled_from(members[:1] * 4 + members), label="group"))
    chosen = [a for a in required if data.draw(st.integers(0, 9), label="keep required") > 0]
    extra = data.draw(st.lists(st.sampled_from(optionals), max_size=4, unique_by=id), label="options") \
        if optionals else []
    chosen += [a for a in extra if a not in chosen]
    for action in chosen:
        flag = data.draw(st.sampled_from(action.option_strings), label="flag")
        if action.nargs == 0:
            argv.append(flag)
            continue
        if isinstance(action.nargs, int):
            count = action.nargs
        elif action.nargs in ("*", "+", "?"):
            count = data.draw(st.integers(1 if action.nargs == "+" else 0, 1 if action.nargs == "?" else 2),
                              label="count")
        else:
            count = 1
        values = [_draw_value(data, action) for _ in range(count)]
        if count == 1 and data.draw(st.integers(0, 9), label="equals") == 0:
            argv.append(f"{flag}={values[0]}")
        else:
            argv += [flag, *values]
    return argv


def _draw_value(data, action) -> str:
    pool = HOSTILE if data.draw(st.integers(0, 9), label="hostile") < 2 else _values_for(action)
    return data.draw(st.sampled_from(pool), label=action.dest)


# ------------------------------------------------------------------------------------------------ the inputs
def make_inputs(root: Path) -> None:
    """The working directory of every case: inputs good, damaged and hand-edited."""
    header = "x,y,z,mx,my,mz"
    (root / "a_file").write_text("not a directory\n")
    (root / "empty_dir").mkdir()
    (root / "ok.csv").write_text(f"{header}\n0,0,0.003,0,0,1\n0.006,0,0.003,0,0,1\n")
    (root / "fast.csv").write_text(f"{header},vx,vy,vz\n0,0,0.003,0,0,1,1e300,0,0\n0.006,0,0.003,0,0,1,0,0,0\n")
    (root / "spin.csv").write_text(f"{header},vx,vy,vz,wx,wy,wz\n0,0,0.003,0,0,1,0,0,0,1e300,0,0\n")
    (root / "noheader.csv").write_text("0,0,0.003,0,0,1\n")
    (root / "binary.csv").write_bytes(bytes(range(256)) * 4)
    (root / "empty.csv").write_text(header + "\n")
    (root / "nan.csv").write_text(f"{header}\n0,0,nan,0,0,1\n")
    (root / "ok.toml").write_text("n = 8\nperiods = 1\n")
    (root / "list.toml").write_text("n = [12, 20]\n")
    (root / "unknown.toml").write_text("radiuss = 1e-3\n")
    (root / "bad.toml").write_text("n = [\n")
    (root / "nested.toml").write_text("[ring]\nn = 5\n")
    (root / "binary.toml").write_bytes(bytes(range(256)))
    os.mkfifo(root / "fifo")
    # a real run, then copies of it damaged or edited by hand
    status = main(["run", "ring", "--n", "8", "--periods", "1", "--no-pictures", "--no-progress", "--out",
                   str(root / "ring_run")])
    assert status == 0
    h5 = "trajectory.h5"

    def edited(name, change):
        shutil.copytree(root / "ring_run", root / name)
        with tables.open_file(str(root / name / h5), "a") as handle:
            change(handle.root._v_attrs)

    edited("edited_scene", lambda attrs: setattr(attrs, "scene", "column"))
    edited("edited_parameters", lambda attrs: setattr(attrs, "parameters", attrs.parameters[:40]))
    edited("parameters_not_object", lambda attrs: setattr(attrs, "parameters", "[1, 2]"))
    edited("parameters_no_scene", lambda attrs: setattr(attrs, "parameters", '{"a": 1}'))

    def bad_n(attrs):
        parameters = json.loads(attrs.parameters)
        parameters["scene_parameters"]["n"] = "eight"
        attrs.parameters = json.dumps(parameters)
    edited("edited_n", bad_n)
    shutil.copytree(root / "ring_run", root / "truncated_h5")
    data = (root / "truncated_h5" / h5).read_bytes()
    (root / "truncated_h5" / h5).write_bytes(data[: len(data) // 3])
    (root / "not_hdf5").mkdir()
    (root / "not_hdf5" / h5).write_text("plain text\n")
    point = root / "sweep_damaged" / "points" / "0123456789abcdef"
    point.mkdir(parents=True)
    (point / "point.json").write_text('{"key": "0123')
    (point / "summary.json").write_text('{"results": {"Omega_N2": 8.')


def snapshot(root: Path) -> dict:
    """Every path below ``root`` with its size and content hash (FIFOs by name only)."""
    state = {}
    for path in sorted(root.rglob("*")):
        if path.is_fifo() or path.is_dir():
            state[str(path.relative_to(root))] = None
        elif path.is_file():
            state[str(path.relative_to(root))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return state


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from omm_magnets.native import native_available
    native_available()            # built and loaded once, before $OMM_MAGNETS_CACHE is fuzzed
    root = tmp_path_factory.mktemp("fuzz_inputs")
    old = os.getcwd()
    os.chdir(root)
    try:
        make_inputs(root)
    finally:
        os.chdir(old)
    return root


@contextlib.contextmanager
def environment(values: dict):
    saved = {name: os.environ.get(name) for name in values}
    try:
        for name, value in values.items():
            if value:
                os.environ[name] = value
            else:
                os.environ.pop(name, None)
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


#: Seconds one case may take: every case only validates, so one that takes longer hangs (a FIFO opened, a
#: scheduler waited on); the alarm turns the hang into a failure naming the case instead of a stuck test run.
CASE_TIMEOUT = 120


class Hung(Exception):
    pass


def _alarm(signum, frame):
    raise Hung(f"the case ran more than {CASE_TIMEOUT} s")


def run_case(root: Path, argv: list, env: dict):
    """``main(argv, validate_only=True)`` in ``root`` under ``env``: (status, stdout, stderr, changed files)."""
    before = snapshot(root)
    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(root)
    try:
        previous = signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(CASE_TIMEOUT)
        with environment(env), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                status = main(list(argv), validate_only=True)
            except SystemExit as exit_:           # only --help and --version may leave this way
                status = exit_.code
            except Hung as hung:
                status = f"hung: {hung}"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        os.chdir(old)
    after = snapshot(root)
    changed = sorted(k for k in set(before) | set(after) if before.get(k, "absent") != after.get(k, "absent"))
    return status, out.getvalue(), err.getvalue(), changed


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def names_an_input(line: str, argv: list, env: dict) -> bool:
    """Whether a refusal's line names something the user gave: an option, a positional's name, a variable, a
    file, or the command word argparse refused."""
    flags = {token.split("=", 1)[0] for token in argv if token.startswith("-")}
    words_of = tuple(argv[:2]) if tuple(argv[:2]) in LEAVES else tuple(argv[:1])
    if words_of in LEAVES:                        # a refusal may name an option the command has but was not given
        flags |= {flag for action in LEAVES[words_of]._actions for flag in action.option_strings}
        flags |= {action.dest.upper() for action in LEAVES[words_of]._actions if not action.option_strings}
    # a positional the user gave, quoted in the line (a directory, a file in it), names the input as well as its
    # name would; short tokens are left out, since a number such as "8" can appear in any message
    given = {token for token in argv[len(words_of):]
             if not token.startswith("-") and len(token) >= 3 and not _is_number(token)}
    words = {"DIR", "SCENE", "COMMAND", "KEY", "argument", "--out", "--config", "--resume", "--input", "--param",
             "--set", "--scheduler"} | flags | given | {name for name, value in env.items() if value}
    return any(word and word in line for word in words)


def check_case(root: Path, argv: list, env: dict) -> None:
    status, out, err, changed = run_case(root, argv, env)
    shown = f"argv={argv!r} env={ {k: v for k, v in env.items() if v} } -> {status}\n{err[-2000:]}"
    assert "Traceback" not in out + err, shown
    assert "internal error" not in err, shown
    assert status in (0, 2), shown
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1, shown
        assert "error" in lines[0], shown
        assert names_an_input(lines[0], argv, env), shown
        assert changed == [], f"a refusal changed {changed}: {shown}"


@st.composite
def command_lines(draw):
    """(argv, env) of one case."""
    class Data:                                   # st.data()'s draw(strategy, label) inside a composite
        @staticmethod
        def draw(strategy, label=None):
            return draw(strategy)
    words = draw(st.sampled_from(NAMES))
    argv = draw_argv(Data, words)
    env = {name: draw(st.sampled_from(values)) if draw(st.integers(0, 3)) == 0 else ""
           for name, values in ENVIRONMENT.items()}
    return argv, env


def test_the_fuzzer_sees_every_command():
    """The commands come from the parser: each scene of ``run``, and every other command."""
    from omm_magnets.runs import scene_modules
    assert {("run", scene) for scene in scene_modules()} <= set(LEAVES)
    assert {("analyze",), ("sweep",), ("bench", "ring"), ("stiffness",), ("buckling",)} <= set(LEAVES)


@settings(max_examples=120, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                 HealthCheck.data_too_large])
@given(case=command_lines())
def test_no_input_reaches_an_internal_error(inputs, case):
    check_case(inputs, *case)


#: CI runs the 2,000 cases derandomized, so that a pass or a failure there is the same on every rerun of one
#: commit; ``OMM_MAGNETS_FUZZ_RANDOM=1`` draws fresh cases each run, which is how new failures are looked for
#: (each found case is fixed at its cause and kept as a test beside the code it concerns).
EXPLORE = os.environ.get("OMM_MAGNETS_FUZZ_RANDOM", "") == "1"


@pytest.mark.slow
@settings(max_examples=2000, deadline=None, database=None, derandomize=not EXPLORE,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                 HealthCheck.data_too_large])
@given(case=command_lines())
def test_no_input_reaches_an_internal_error_2000(inputs, case):
    check_case(inputs, *case)
