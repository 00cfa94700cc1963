"""Shared fixtures: random non-overlapping dipole configurations, the test platforms."""
from __future__ import annotations

import numpy as np
import pytest

#: Platforms every engine test runs on (both double precision for the compound-bond forces).
DOUBLE_PLATFORMS = ("Reference", "CPU")


def _random_configuration(rng, n, low=-6.0, high=6.0, min_distance=2.2, unit=True):
    """``n`` centres uniform in the cube ``[low, high]^3`` no two closer than ``min_distance`` (rejection, natural
    units), and ``n`` random directions (unit vectors unless ``unit=False``)."""
    centres = []
    while len(centres) < n:
        trial = rng.uniform(low, high, 3)
        if all(np.linalg.norm(trial - c) >= min_distance for c in centres):
            centres.append(trial)
    directions = rng.normal(size=(n, 3))
    if unit:
        directions /= np.linalg.norm(directions, axis=1)[:, None]
    return np.array(centres), directions


@pytest.fixture(scope="session")
def random_configuration():
    """``random_configuration(rng, n, low, high, min_distance, unit)``: see :func:`_random_configuration`."""
    return _random_configuration


@pytest.fixture(scope="session")
def native_plugin():
    """The native plugin, built and loaded. A skip only where it cannot be built (no compiler or no OpenMM
    headers: :func:`omm_magnets.native.build.find_toolchain`); where a toolchain is present a failed build (a C++
    compile error) fails every test that needs it, with the compiler's reason."""
    from omm_magnets.native import build, native_available
    try:
        build.find_toolchain()
    except build.NativeBuildError as error:
        pytest.skip(f"native plugin cannot be built here: {error}")
    ok, reason = native_available()
    assert ok, f"a toolchain is present but the native plugin does not build: {reason}"
    return reason


@pytest.fixture
def fresh_native(monkeypatch, tmp_path):
    """This process as a new one would be for the native plugin: not asked for yet, its fallback notice not yet
    printed, an empty cache (``tmp_path/cache``), ``$OMM_MAGNETS_SIMD`` unset, ``tmp_path`` the working folder.
    Returns ``monkeypatch``, to set more of the environment (``$CXX``, ``PATH``). The library loaded before, if any,
    stays loaded (a process cannot unload it); what is tested is what the package decides and says."""
    import omm_magnets.native as native
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setattr(native, "_announced", [])
    monkeypatch.setenv("OMM_MAGNETS_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("OMM_MAGNETS_SIMD", raising=False)
    monkeypatch.chdir(tmp_path)
    return monkeypatch


@pytest.fixture(autouse=True)
def _native_where_a_test_asks_for_it(request):
    """A test parametrised with ``integrator="native"`` or ``engine="native"`` needs the plugin (skip/fail as
    :func:`native_plugin`)."""
    params = getattr(getattr(request.node, "callspec", None), "params", {})
    if "native" in (params.get("integrator"), params.get("engine")):
        request.getfixturevalue("native_plugin")


@pytest.fixture(scope="session")
def lammps_library():
    """``lammps.lammps`` with the mpich wheel's libmpi loaded (benchmarks/lammps_cylinder.py's loader). A skip only
    where the ``lammps`` distribution is not installed (a platform without its wheel); where it is installed (the
    ``[test]`` extra declares it) a LAMMPS that does not load, or lacks pair granular, fails every test that needs
    it, with the reason."""
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "lammps_cylinder.py"
    spec = importlib.util.spec_from_file_location("lammps_cylinder_loader", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    reason = module.lammps_unavailable()     # raises where lammps is installed but broken
    if reason:
        pytest.skip(reason)
    return module.import_lammps()
