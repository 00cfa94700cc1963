"""``omm-magnets doctor``: what this machine will run, as text and as JSON, checked against the machine itself
(the compiler's own version line, OpenMM's platform list, numpy's CPU features, the plugin loaded in this process)
and with the plugin's inputs taken away (no compiler, an empty cache, ``--no-build``). In this process: under a
second each.
"""
from __future__ import annotations

import json

import openmm
import pytest

from omm_magnets.cli import main
from omm_magnets.commands import doctor
from omm_magnets.native import SIMD_LEVELS, build, kernel_instruction_set
from omm_magnets.native.platforms import available_cores, instruction_sets


def run_doctor(capsys, *flags):
    capsys.readouterr()
    status = main(["doctor", *flags])
    out, err = capsys.readouterr()
    return status, out, err


def test_doctor_reports_this_machine(native_plugin, capsys):
    status, out, _ = run_doctor(capsys, "--json")
    assert status == 0
    found = json.loads(out)
    path, version = build.find_compiler()
    assert found["compiler"] == {"name": build.compiler_name(), "path": path, "version": version, "problem": None}
    names = [openmm.Platform.getPlatform(i).getName() for i in range(openmm.Platform.getNumPlatforms())]
    assert found["openmm"]["version"] == openmm.version.full_version and found["openmm"]["platforms"] == names
    assert set(found["openmm"]["gpu"]) == {"OpenCL", "CUDA", "HIP"}
    for name, state in found["openmm"]["gpu"].items():
        assert state == "available" if name in names else state.startswith("not available")
    assert found["cpu"]["instruction_sets"] == list(instruction_sets())
    assert found["cpu"]["kernels_use"] == kernel_instruction_set() and found["cpu"]["kernels_use"] in SIMD_LEVELS
    assert found["threads"]["kernels"] == available_cores()
    assert found["plugin"] == {"library": native_plugin, "built": True, "loads": True, "problem": None, "detail": ""}
    assert found["runs"]["dipole_engine"] == "native" and found["runs"]["platform"] == "Reference"
    assert found["cache"]["writable"] is True
    # The text report says the same, one labelled line each.
    status, out, _ = run_doctor(capsys)
    assert status == 0
    lines = dict(line.split(":", 1) for line in out.splitlines() if ":" in line and not line.startswith(" "))
    assert version in lines["C++ compiler"] and path in lines["C++ compiler"]
    assert openmm.version.full_version in lines["OpenMM"] and ", ".join(names) in lines["OpenMM"]
    assert lines["kernels use"].split()[0] == found["cpu"]["kernels_use"]
    assert lines["native plugin"].strip() == f"loads: {native_plugin}"
    assert lines["threads"].split()[0] == str(available_cores())
    assert "dipole_engine native, integrator native, platform Reference" in lines["runs"]


def test_doctor_without_a_compiler_says_why_and_what_runs_instead(fresh_native, capsys):
    fresh_native.setenv("CXX", "/nowhere/c++")
    status, out, err = run_doctor(capsys, "--json")
    assert status == 0 and "compiling" not in err
    found = json.loads(out)
    reason = "no C++ compiler '/nowhere/c++' on PATH; set $CXX"
    assert found["compiler"] == {"name": "/nowhere/c++", "path": None, "version": None, "problem": reason}
    assert found["plugin"]["loads"] is False and found["plugin"]["problem"] == reason
    assert found["runs"]["dipole_engine"] == "custom" and found["runs"]["platform"] == "CPU"
    assert reason in found["runs"]["why"]
    assert found["cpu"]["kernels_use"] is None            # no kernels run: none is claimed
    assert found["cpu"]["instruction_sets"] == list(instruction_sets())
    fresh_native.setattr("omm_magnets.native._loaded", {})
    status, out, _ = run_doctor(capsys)
    assert status == 0
    assert f"C++ compiler:     {reason}" in out
    assert f"not built, not loaded: {reason}" in out
    assert "kernels use:      none: the plugin is not loaded" in out
    assert "dipole_engine custom, integrator custom, platform CPU" in out


def test_doctor_no_build_only_looks(fresh_native, capsys, tmp_path):
    try:
        build.find_toolchain()
    except build.NativeBuildError as error:
        pytest.skip(f"nothing to build without a toolchain: {error}")
    status, out, err = run_doctor(capsys, "--json", "--no-build")
    found = json.loads(out)
    assert status == 0 and "compiling" not in err and not (tmp_path / "cache").exists()
    assert found["plugin"]["built"] is False and found["plugin"]["loads"] is None
    assert "not built yet" in found["plugin"]["problem"]


def test_doctor_reports_a_compiler_error_whole(fresh_native, capsys, tmp_path):
    # A compiler that fails: the one-line reason in the report, its whole output after it.
    script = tmp_path / "failing-c++"
    script.write_text('#!/bin/sh\n[ "$1" = "--version" ] && { echo "failing-c++ 1"; exit 0; }\n'
                      'echo "a.cpp:1:1: error: first" >&2; echo "a.cpp:2:1: note: second" >&2; exit 1\n')
    script.chmod(0o755)
    fresh_native.setenv("CXX", str(script))
    status, out, _ = run_doctor(capsys)
    assert status == 0
    assert "not loaded: compiling the plugin with" in out and "(exit 1: a.cpp:1:1: error: first)" in out
    assert out.rstrip().endswith("a.cpp:1:1: error: first\na.cpp:2:1: note: second")


@pytest.mark.parametrize("value", ["sse9", "AVX2"])
def test_doctor_refuses_an_unknown_simd_level(fresh_native, capsys, value):
    fresh_native.setenv("OMM_MAGNETS_SIMD", value)
    status, out, err = run_doctor(capsys)
    assert status == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "OMM_MAGNETS_SIMD" in err and "avx512, avx2, portable" in err


@pytest.mark.parametrize("features,machine,ceiling,expected", [
    ({"AVX512F", "AVX2", "FMA3"}, "x86_64", None, "avx512"),
    ({"AVX512F", "AVX2", "FMA3"}, "AMD64", "avx2", "avx2"),          # Windows spells the machine AMD64
    ({"AVX512F", "AVX2", "FMA3"}, "x86_64", "portable", "portable"),
    ({"AVX2", "FMA3"}, "x86_64", None, "avx2"),                      # this machine's kind
    ({"AVX2"}, "x86_64", None, "portable"),                          # AVX2 without FMA: the library's rule
    ({"NEON", "ASIMD"}, "arm64", None, "portable"),                  # ARM: the kernels have no NEON path yet
])
def test_kernel_instruction_set_follows_the_librarys_rule(monkeypatch, features, machine, ceiling, expected):
    # The rule of useAvx512/useAvx2 in magnet_plugin.h: the widest the CPU has that $OMM_MAGNETS_SIMD allows.
    monkeypatch.delenv("OMM_MAGNETS_NO_AVX512", raising=False)
    if ceiling is None:
        monkeypatch.delenv("OMM_MAGNETS_SIMD", raising=False)
    else:
        monkeypatch.setenv("OMM_MAGNETS_SIMD", ceiling)
    assert kernel_instruction_set(features, machine) == expected


def test_gpu_load_failures_are_read_by_library():
    failure = ("Error loading library /x/OpenMM.libs/lib/plugins/libOpenMMOpenCL.so: libOpenCL.so.1: cannot open "
               "shared object file: No such file or directory")
    assert doctor._load_failure(failure) == ("/x/OpenMM.libs/lib/plugins/libOpenMMOpenCL.so",
                                             "libOpenCL.so.1: cannot open shared object file: No such file or "
                                             "directory")
