"""``omm-magnets doctor [--json] [--no-build]``: what this machine will run, and why.

Reports the CPU (model, the instruction sets the kernels are written for that it has, the one the loaded
kernels use, as the library says where it does, and ``$OMM_MAGNETS_SIMD``), the C++ compiler (``$CXX`` or the default, its version, or why there is none), the
OpenMM version, its platforms and why the others (OpenCL, CUDA) did not load, the threads the kernels get, the
plugin cache (folder, writable or not, the library of this build), whether the native plugin builds and loads
(or why not, with the compiler's output), and what ``--platform auto --dipole-engine auto --integrator auto`` runs
therefore. Like a run, it compiles the plugin where the cache has none (saying so on stderr; ``--no-build`` only
looks). Exit status 0 whatever it finds (it is a report); 2 for an unknown ``$OMM_MAGNETS_SIMD`` or
``$OMM_MAGNETS_THREADS``, as for every command.
"""
from __future__ import annotations

import json
import os
import platform
import re
import sys
import tempfile
from pathlib import Path

import openmm

from .. import __version__
from ..native import (CUSTOM_FORCES_COST, SIMD_VARIABLE, NativeBuildError, build, kernel_build_description,
                      kernel_instruction_set, load_plugin, simd_level)
from ..native.platforms import THREADS_VARIABLE, available_cores, choose_platform, cpu_model, instruction_sets

#: The GPU platforms a user may look for, reported as present or with OpenMM's reason for their absence.
GPU_PLATFORMS = ("OpenCL", "CUDA", "HIP")
#: Where a platform's plugin is missing altogether: how to get it (docs/gpu.md has the details).
GPU_HINTS = {"CUDA": "; with an NVIDIA GPU: python -m pip install \"openmm[cuda12]\", see docs/gpu.md",
             "OpenCL": "; see docs/gpu.md (POCL runs OpenCL on the CPU)"}


def register(subparsers) -> None:
    parser = subparsers.add_parser("doctor", help="what this machine will run (compiler, instruction set, "
                                                  "platforms, threads, native plugin) and why",
                                   description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the text report")
    parser.add_argument("--no-build", action="store_true",
                        help="do not compile the plugin where the cache has none: only say whether it is built")
    parser.set_defaults(func=main)


def compiler_report() -> dict:
    name = build.compiler_name()
    try:
        path, version = build.find_compiler()
    except NativeBuildError as error:
        return {"name": name, "path": None, "version": None, "problem": str(error)}
    return {"name": name, "path": path, "version": version, "problem": None}


def _load_failure(message: str) -> tuple[str, str]:
    """``(library, reason)`` of one of ``openmm.Platform.getPluginLoadFailures()``
    ("Error loading library PATH: REASON")."""
    found = re.match(r"Error loading library (.+?): (.*)", message)
    return (found.group(1), found.group(2)) if found else ("", message)


def openmm_report() -> dict:
    names = [openmm.Platform.getPlatform(i).getName() for i in range(openmm.Platform.getNumPlatforms())]
    failures = list(openmm.Platform.getPluginLoadFailures())
    gpu = {}
    for platform_name in GPU_PLATFORMS:
        if platform_name in names:
            gpu[platform_name] = "available"
        else:
            why = [reason for library, reason in map(_load_failure, failures)
                   if Path(library).stem.removeprefix("lib") == f"OpenMM{platform_name}"]
            gpu[platform_name] = (f"not available: {why[0]}" if why else
                                  f"not available (OpenMM has no plugin for it here{GPU_HINTS.get(platform_name, '')})")
    try:
        include_dir, library_dir = build.openmm_folders()
        problem = None
    except NativeBuildError as error:
        include_dir, library_dir, problem = None, None, str(error)
    return {"version": openmm.version.full_version, "platforms": names, "gpu": gpu,
            "library_dir": str(library_dir) if library_dir else openmm.version.openmm_library_path,
            "include_dir": str(include_dir) if include_dir else None, "headers_problem": problem}


def cache_report() -> dict:
    try:
        root = build.cache_root()
    except NativeBuildError as error:
        return {"folder": None, "writable": False, "problem": str(error)}
    probe = root
    while not probe.exists() and probe != probe.parent:   # the nearest folder that exists is where it is made
        probe = probe.parent
    writable, problem = False, None
    try:
        if probe.is_dir():
            with tempfile.TemporaryFile(dir=probe):
                writable = True
        else:
            problem = f"{probe} is not a folder"
    except OSError as error:
        problem = f"{probe}: {error.strerror or error}"
    return {"folder": str(root), "writable": writable, "problem": problem}


def plugin_report(build_it: bool) -> dict:
    try:
        library = build.library_path()
    except NativeBuildError as error:
        return {"library": None, "built": False, "loads": False, "problem": str(error), "detail": error.detail}
    if not build_it and not library.is_file():
        return {"library": str(library), "built": False, "loads": None,
                "problem": "not built yet (--no-build): the first run compiles it", "detail": ""}
    try:
        load_plugin()
    except NativeBuildError as error:
        return {"library": str(library), "built": library.is_file(), "loads": False, "problem": str(error),
                "detail": error.detail}
    return {"library": str(library), "built": True, "loads": True, "problem": None, "detail": ""}


def report(build_it: bool = True) -> dict:
    """Everything ``doctor`` prints, as one JSON-ready dict."""
    level = simd_level()                      # an unknown $OMM_MAGNETS_SIMD: InputError naming it (exit 2)
    threads = available_cores()               # an unknown $OMM_MAGNETS_THREADS: likewise
    plugin = plugin_report(build_it)
    native = bool(plugin["loads"])
    choice = choose_platform(20, native)
    return {
        "omm_magnets": __version__,
        "python": platform.python_version(),
        "system": f"{platform.system()} {platform.release()} ({platform.machine()})",
        "cpu": {"model": cpu_model(), "machine": platform.machine(), "instruction_sets": list(instruction_sets()),
                "kernels_use": kernel_instruction_set() if native else None,
                "kernels_build": kernel_build_description() if native else None, SIMD_VARIABLE: level or None},
        "compiler": compiler_report(),
        "openmm": openmm_report(),
        "threads": {"kernels": threads, THREADS_VARIABLE: os.environ.get(THREADS_VARIABLE) or None},
        "cache": cache_report(),
        "plugin": plugin,
        "runs": {"dipole_engine": "native" if native else "custom", "integrator": "native" if native else "custom",
                 "platform": choice.platform,
                 "why": ("the native plugin loads: its kernels and step, on the Reference platform" if native else
                         f"the native plugin is unavailable ({plugin['problem']}): OpenMM custom forces and the "
                         f"CustomIntegrator on the CPU platform, {CUSTOM_FORCES_COST}")},
    }


def text(found: dict) -> str:
    """The report as aligned ``label: value`` lines."""
    cpu, compiler, mm, cache, plugin, runs = (found[k] for k in ("cpu", "compiler", "openmm", "cache", "plugin",
                                                                 "runs"))
    rows = [
        ("omm-magnets", f"{found['omm_magnets']} on Python {found['python']}, {found['system']}"),
        ("CPU", cpu["model"]),
        ("instruction sets", ", ".join(cpu["instruction_sets"]) or "none of AVX2, AVX-512, NEON, SVE detected"),
        ("kernels use", (f"{cpu['kernels_use']} (${SIMD_VARIABLE}: {cpu[SIMD_VARIABLE] or 'unset, the default'})"
                         + (f"; {cpu['kernels_build']}" if cpu["kernels_build"] else "")) if cpu["kernels_use"] else
                        "none: the plugin is not loaded (the custom forces run instead)"),
        ("C++ compiler", f"{compiler['path']}: {compiler['version']}" if compiler["path"] else compiler["problem"]),
        ("OpenMM", f"{mm['version']}, platforms {', '.join(mm['platforms'])}"),
        *((f"  {name}", state) for name, state in mm["gpu"].items()),
        ("OpenMM headers", mm["include_dir"] or mm["headers_problem"]),
        ("threads", f"{found['threads']['kernels']} (${THREADS_VARIABLE}: "
                    f"{found['threads'][THREADS_VARIABLE] or 'unset, every core this process may use'})"),
        ("cache", f"{cache['folder']} ({'writable' if cache['writable'] else 'NOT writable: ' + str(cache['problem'])})"),
        ("native plugin", ("loads: " + plugin["library"]) if plugin["loads"] else
                          f"{'built' if plugin['built'] else 'not built'}, not loaded: {plugin['problem']}"),
        ("runs", f"dipole_engine {runs['dipole_engine']}, integrator {runs['integrator']}, platform "
                 f"{runs['platform']}: {runs['why']}"),
    ]
    width = max(len(label) for label, _ in rows)
    lines = [f"{label + ':':<{width + 1}} {value}" for label, value in rows]
    if plugin.get("detail"):
        lines += ["", "compiler output:", plugin["detail"].rstrip()]
    return "\n".join(lines)


def main(args) -> int:
    found = report(build_it=not args.no_build)
    print(json.dumps(found, indent=1) if args.json else text(found))
    sys.stdout.flush()
    return 0
