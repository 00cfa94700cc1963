"""Where the native plugin cannot be built or loaded, the package still imports and runs on the OpenMM custom forces,
and says so: one line on stderr per process, with the reason and the cost, never a traceback (issue 28).

Each case runs the command line in this process with the plugin's state of this process set aside (``fresh``:
tests/conftest.py's ``fresh_native``), its own environment and an empty cache of its own unless
the case is about a cached library; the hidden ``fcntl`` (absent on Windows) needs a fresh process. The ring of
``omm-magnets bench ring`` at N = 8 for a few steps costs well under a second on the custom forces.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import openmm
import pytest

import omm_magnets.native as native
from omm_magnets.cli import main
from omm_magnets.native import CUSTOM_FORCES_COST, build, fallback_notice

NOTICE = "native kernels unavailable ("
BENCH = ["bench", "ring", "--n", "8", "--steps", "20", "--warmup", "0", "--repeats", "1", "--json"]


@pytest.fixture
def fresh(fresh_native):
    return fresh_native


def run(args, capsys):
    """``omm-magnets args`` in this process: (exit status, the JSON it printed or None, stderr lines)."""
    capsys.readouterr()
    status = main(list(args))
    out, err = capsys.readouterr()
    lines = out.strip().splitlines()
    printed = json.loads(lines[-1]) if lines and lines[-1].startswith("{") else None
    return status, printed, err.strip().splitlines()


def assert_custom_with_one_notice(status, printed, stderr, *says):
    """The run succeeded on the custom forces and printed the fallback notice once, naming each of ``says``."""
    assert status == 0, stderr
    assert printed["dipole_engine"] == "custom" and printed["integrator"] == "custom"
    notices = [line for line in stderr if NOTICE in line]
    assert len(notices) == 1, stderr
    assert not any("Traceback" in line for line in stderr), stderr
    for words in says:
        assert words in notices[0], notices[0]
    assert CUSTOM_FORCES_COST in notices[0] and "custom forces" in notices[0]
    return notices[0]


def fake_compiler(folder: Path, body: str) -> Path:
    """An executable ``fake-c++`` that answers ``--version`` and otherwise runs the shell ``body`` (``$out`` is
    the file after ``-o``)."""
    script = folder / "fake-c++"
    script.write_text(textwrap.dedent("""\
        #!/bin/sh
        if [ "$1" = "--version" ]; then echo "fake-c++ 1.0"; exit 0; fi
        out=""; previous=""
        for argument in "$@"; do [ "$previous" = "-o" ] && out="$argument"; previous="$argument"; done
        """) + body + "\n")
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return script


posix_only = pytest.mark.skipif(os.name != "posix", reason="the fake compilers are POSIX shell scripts")


def test_no_compiler_on_path(fresh, capsys):
    # $CXX unset and a PATH holding only this Python's folder: no g++ (or clang++ on macOS) to be found.
    fresh.delenv("CXX", raising=False)
    fresh.setenv("PATH", str(Path(sys.executable).parent))
    notice = assert_custom_with_one_notice(*run(BENCH, capsys), f"no C++ compiler {build.default_compiler()!r}",
                                           "set $CXX")
    assert "CustomIntegrator" in notice


def test_compiler_named_by_cxx_missing(fresh, capsys):
    fresh.setenv("CXX", "/nowhere/c++")
    assert_custom_with_one_notice(*run(BENCH, capsys), "no C++ compiler '/nowhere/c++'")


@posix_only
@pytest.mark.parametrize("broken,says", [
    ("false", "/bin/false does not run ('--version' exited 1"),     # $CXX=/bin/false: exits 1 whatever it is asked
    ("failing", "failed (exit 1: magnet_plugin.cpp:1:1: error: simulated failure)"),   # a compile error
])
def test_broken_compiler_gives_the_notice_not_a_traceback(fresh, capsys, tmp_path, broken, says):
    compiler = "/bin/false" if broken == "false" else fake_compiler(
        tmp_path, 'echo "In file included from x.h:1," >&2; echo "magnet_plugin.cpp:1:1: error: simulated failure" >&2; '
                  'exit 1')
    fresh.setenv("CXX", str(compiler))
    assert_custom_with_one_notice(*run(BENCH, capsys), says)


@posix_only
def test_build_says_it_compiles_and_a_library_that_does_not_load_falls_back(fresh, capsys, tmp_path):
    # A "compiler" that writes a file that is no shared library: the build reports that it compiles and how long it
    # took, the library lands in the cache, and loading it fails: the notice names the file and how to rebuild.
    fresh.setenv("CXX", str(fake_compiler(tmp_path, 'echo "not a shared library" > "$out"')))
    status, printed, stderr = run(BENCH, capsys)
    assert any("compiling the native kernels with fake-c++" in line for line in stderr), stderr
    assert any("native kernels compiled in" in line for line in stderr), stderr
    [library] = (tmp_path / "cache").rglob(build.LIBRARY_NAME)
    assert_custom_with_one_notice(status, printed, stderr, f"the cached plugin {library} does not load",
                                  "delete it to rebuild")
    # The next process finds the same file in the cache: no compile, the same notice.
    fresh.setattr(native, "_loaded", {})
    fresh.setattr(native, "_announced", [])
    status, printed, stderr = run(BENCH, capsys)
    assert not any("compiling" in line for line in stderr)
    assert_custom_with_one_notice(status, printed, stderr, "does not load")


def test_corrupt_cached_library_of_the_real_toolchain(fresh, capsys):
    # The library of this machine's real toolchain (its key) replaced by garbage: no compile is tried (the file is
    # there), loading fails, the run falls back.
    try:
        library = build.library_path()
    except build.NativeBuildError as error:
        pytest.skip(f"no toolchain to key a cached library: {error}")
    library.parent.mkdir(parents=True)
    library.write_bytes(b"\x7fELF truncated")
    status, printed, stderr = run(BENCH, capsys)
    assert not any("compiling" in line for line in stderr)
    assert_custom_with_one_notice(status, printed, stderr, f"the cached plugin {library} does not load")


def test_unwritable_cache(fresh, capsys, tmp_path):
    # The cache "folder" is a file: nothing can be created below it (root included, unlike a chmod).
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    fresh.setenv("OMM_MAGNETS_CACHE", str(blocker))
    try:
        build.find_toolchain()
    except build.NativeBuildError as error:
        pytest.skip(f"the cache is reached only where a toolchain is found: {error}")
    assert_custom_with_one_notice(*run(BENCH, capsys), f"cannot write the plugin cache {blocker}",
                                  "$OMM_MAGNETS_CACHE")


FCNTL_HIDDEN = textwrap.dedent("""
    import os, sys, warnings
    sys.modules["fcntl"] = None                   # as on Windows: `import fcntl` raises ImportError
    warnings.simplefilter("ignore")               # filelock warns that only its soft lock is left
    import omm_magnets.engine
    from omm_magnets.cli import main
    from omm_magnets.native import build
    path, built = build.ensure_built()            # the fake compiler of $CXX, under filelock's soft lock
    print(path, built, flush=True)
    os.environ.update(CXX="/nowhere/c++", OMM_MAGNETS_CACHE=sys.argv[1])
    sys.exit(main(sys.argv[2:]))                  # then a run that cannot build, on another empty cache
""")


@posix_only
def test_imports_builds_and_runs_without_fcntl(tmp_path):
    # fcntl hidden: the package imports; a build takes filelock's soft lock, writes the library and releases the
    # lock (its file removed); a run that cannot build falls back with the notice. A fresh process: `fcntl` must be
    # missing before anything imports it.
    compiler = fake_compiler(tmp_path, 'echo "library" > "$out"')
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k != "OMM_MAGNETS_SIMD"}
    env.update(CXX=str(compiler), OMM_MAGNETS_CACHE=str(cache))
    result = subprocess.run([sys.executable, "-c", FCNTL_HIDDEN, str(tmp_path / "empty"), *BENCH], capture_output=True,
                            text=True, env=env, cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stderr
    path, built = result.stdout.splitlines()[0].split()
    assert built == "True" and Path(path).read_text() == "library\n"
    assert not list((cache / "native").glob("*.lock"))
    printed = json.loads(result.stdout.splitlines()[-1])
    assert_custom_with_one_notice(0, printed, result.stderr.splitlines(), "no C++ compiler '/nowhere/c++'")


def test_notice_once_per_process_and_reason_recorded(fresh):
    # Two systems built in one process: one notice; each records the reason beside dipole_engine.
    from omm_magnets.engine import EngineOptions
    from omm_magnets.systems.ring import RingScene
    fresh.setenv("CXX", "/nowhere/c++")
    reason = "no C++ compiler '/nowhere/c++' on PATH; set $CXX"
    printed = []
    fresh.setattr(native, "notify", printed.append)
    for options in (EngineOptions(), EngineOptions(integrator="custom")):
        msys = RingScene(8, amplitude=0.02).build(options)
        assert (msys.dipole_engine, msys.integrator, msys.parameters["native_unavailable"]) == \
            ("custom", "custom", reason)
    assert printed == [fallback_notice(reason, "OpenMM custom forces and the CustomIntegrator")]
    # custom asked for: nothing fell back, nothing to say
    msys = RingScene(8, amplitude=0.02).build(EngineOptions(dipole_engine="custom", integrator="custom"))
    assert "native_unavailable" not in msys.parameters


def test_summary_records_the_fallback(fresh, capsys, tmp_path):
    # A whole run (the ring at N = 8 for one period) on a machine with no compiler: summary.json keeps
    # dipole_engine "custom" and why.
    fresh.setenv("CXX", "/nowhere/c++")
    status, _, stderr = run(["run", "ring", "--n", "8", "--periods", "1", "--no-pictures", "--no-progress",
                             "--out", "out"], capsys)
    assert status == 0, stderr
    assert len([line for line in stderr if NOTICE in line]) == 1
    parameters = json.loads((tmp_path / "out" / "summary.json").read_text())["parameters"]
    assert parameters["dipole_engine"] == "custom"
    assert parameters["native_unavailable"] == "no C++ compiler '/nowhere/c++' on PATH; set $CXX"


def test_notice_reaches_the_user_through_a_captured_stderr(fresh, capfd):
    # A sweep runs each point with stdout and stderr redirected into a string buffer (omm_magnets.sweep.run_point,
    # validate_point): the notice goes to the process's own stderr as well, so a sweep's workers and a reproduce
    # run still say it, once each.
    from omm_magnets.engine import EngineOptions
    from omm_magnets.systems.ring import RingScene
    fresh.setenv("CXX", "/nowhere/c++")
    for _ in range(2):
        captured = io.StringIO()
        with contextlib.redirect_stderr(captured):
            RingScene(8, amplitude=0.02).build(EngineOptions())
    real = [line for line in capfd.readouterr().err.splitlines() if NOTICE in line]
    assert len(real) == 1 and "no C++ compiler '/nowhere/c++'" in real[0]


def test_unknown_simd_level_still_exits_2_naming_the_variable(fresh, capsys):
    fresh.setenv("OMM_MAGNETS_SIMD", "sse9")
    status, printed, stderr = run(BENCH, capsys)
    assert status == 2 and printed is None
    assert len(stderr) == 1 and "OMM_MAGNETS_SIMD" in stderr[0] and "avx512, avx2, portable" in stderr[0]


def test_notice_is_one_line_of_a_long_reason():
    reason = "compiling failed\n" + "x" * 5000
    notice = fallback_notice(reason)
    assert "\n" not in notice and "compiling failed" in notice and "x" not in notice.split("(", 1)[1].split(")")[0]
    assert len(fallback_notice("y" * 5000)) < 600


@pytest.mark.parametrize("output,line", [
    # GCC's "included from" lines name the file, not the error: the reason is the line that reports it
    ("In file included from /x/error_codes.h:3,\n/x/a.cpp:1:10: fatal error: simde/x86/avx512.h: No such file\n"
     "compilation terminated.", "/x/a.cpp:1:10: fatal error: simde/x86/avx512.h: No such file"),
    ("a.cpp(3): error C2065: 'x': undeclared identifier", "a.cpp(3): error C2065: 'x': undeclared identifier"),
    ("/usr/bin/ld: a.o: in function f:\n/usr/bin/ld: a.o: undefined reference to `g'\ncollect2: error: ld returned 1",
     "/usr/bin/ld: a.o: undefined reference to `g'"),
    ("something odd\nthe last word", "the last word"),
    ("", "no output"),
])
def test_compile_failure_reason_is_the_line_that_reports_the_error(output, line):
    assert build.compiler_error_line(output) == line


@pytest.mark.parametrize("system,openmm_names,plugin", [
    ("Linux", ("libOpenMM.so",), "libMagnetDipolePlugin.so"),
    ("Darwin", ("libOpenMM.dylib",), "libMagnetDipolePlugin.dylib"),
    ("Windows", ("OpenMM.lib", "OpenMM.dll"), "MagnetDipolePlugin.dll"),
])
def test_openmm_library_is_found_under_each_systems_name(monkeypatch, tmp_path, system, openmm_names, plugin):
    # A wheel laid out as on `system` (OpenMM.libs/include with the headers, OpenMM.libs/lib with that system's
    # library): found there, and refused naming the file where only another system's library is present.
    include = Path(openmm.version.openmm_library_path).parent / "include"
    fake = tmp_path / "OpenMM.libs"
    (fake / "lib").mkdir(parents=True)
    (fake / "include").symlink_to(include, target_is_directory=True)
    monkeypatch.setattr(build.platform, "system", lambda: system)
    monkeypatch.setattr(openmm.version, "openmm_library_path", str(fake / "lib"))
    assert build.plugin_library_name() == plugin and build.openmm_library_names() == openmm_names
    other = "libOpenMM.dylib" if system != "Darwin" else "libOpenMM.so"
    (fake / "lib" / other).write_text("")
    with pytest.raises(build.NativeBuildError, match=" or ".join(openmm_names)):
        build.openmm_folders()
    (fake / "lib" / openmm_names[-1]).write_text("")
    assert build.openmm_folders() == (fake / "include", fake / "lib")
    assert build.default_compiler() == ("clang++" if system == "Darwin" else "g++")


@pytest.mark.slow
def test_sweep_workers_say_it_and_record_it(tmp_path):
    # A real sweep (2 points, 1 Dask worker process) with no compiler: the parent (which builds each point once to
    # validate it) and the worker each print the notice once, through the sweep's captured output, and every
    # point's summary.json records the reason. About 45 s here.
    env = {k: v for k, v in os.environ.items() if k != "OMM_MAGNETS_SIMD"}
    env.update(CXX="/nowhere/c++", OMM_MAGNETS_CACHE=str(tmp_path / "cache"))
    result = subprocess.run([sys.executable, "-m", "omm_magnets.cli", "sweep", "ring", "--param", "n=8:12:4",
                             "--set", "periods=1", "--set", "no_pictures=true", "--workers", "1", "--no-progress",
                             "--out", str(tmp_path / "sweep")], capture_output=True, text=True, env=env,
                            cwd=tmp_path, timeout=600)
    assert result.returncode == 0, result.stderr
    assert result.stderr.count(NOTICE) == 2, result.stderr          # the parent and the one worker
    summaries = sorted((tmp_path / "sweep").rglob("summary.json"))
    assert len(summaries) == 2
    for path in summaries:
        parameters = json.loads(path.read_text())["parameters"]
        assert parameters["dipole_engine"] == "custom"
        assert parameters["native_unavailable"] == "no C++ compiler '/nowhere/c++' on PATH; set $CXX"
