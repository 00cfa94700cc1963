r"""A native OpenMM plugin for the all-pairs dipole force and the Hertz contact (C++, CPU and Reference platforms).

``MagnetDipoleForce`` computes exactly what :func:`omm_magnets.forces.dipole_force` computes, for centres
``0..n-1`` and orientation particles ``n..2n-1`` (position = dipole direction :math:`\hat m_i`):

.. math:: U = k \sum_{i<j} \left[\frac{\hat m_i\cdot\hat m_j}{r^3} - 3\frac{(\hat m_i\cdot r)(\hat m_j\cdot r)}{r^5}\right]

with forces ``-dU/dr`` on the centres and ``-dU/dm`` on the orientation particles, in double precision, no cutoff,
the pair rows split over the kernel's own threads (``threads``, default every core; Reference and CPU alike).
``k`` is the context global parameter ``k_dip`` (the same name as the custom force's), so
``context.setParameter("k_dip", k)`` changes it.

``MagnetHertzContactForce`` (:func:`native_contact_force`) computes exactly what
:func:`omm_magnets.forces.hertz_contact_force` computes, on the centres only:

.. math:: U = \sum_{i<j} \tfrac{2}{5} k \max(0, d_0 - r_{ij})^{5/2}

over the pairs that are not both clamped, with the global parameters ``k_hertz`` and ``d0`` of the custom force.
It tests exactly the pairs of a Verlet list with a skin of 0.1 ``d0``, rebuilt only when a sphere has moved more
than half the skin since the last build (or ``d0`` changed), so no overlapping pair is missed and no cutoff is
added; the list is kept in the order of the all-pairs loop, so the sums are that loop's to the bit. It is built
from all pairs below 200 spheres and from a cell list above, and its pairs are split over the kernel's threads
above 20,000 spheres (``THREADS_ABOVE``: below that a second thread was measured not to gain).

The plugin has no SWIG wrapper. The library is compiled on first use (see :mod:`omm_magnets.native.build`),
loaded with ``openmm.Platform.loadPluginLibrary`` (which runs its ``registerKernelFactories``; its serialization
proxy registers itself when the library loads), and the Force is created by deserialising its XML with
``openmm.XmlSerializer``. A System holding the force can be serialised and deserialised once :func:`load_plugin`
has run in the process.

Usage::

    ok, reason = native_available()
    force = native_dipole_force(n, prefactor) if ok else forces.dipole_force(n, prefactor)
    contact = native_contact_force(n, diameter, k) if ok else forces.hertz_contact_force(n, diameter, k)
"""
from __future__ import annotations

import ctypes
import math
import numbers
import os
import platform
import threading
from xml.sax.saxutils import quoteattr

import openmm

from omm_magnets.errors import require
from omm_magnets.native.build import NativeBuildError, ensure_built, notify
from omm_magnets.native.platforms import instruction_sets

__all__ = ["native_available", "native_dipole_force", "native_contact_force", "load_plugin", "NativeBuildError",
           "kernel_threads", "simd_level", "kernel_instruction_set", "kernel_build_description", "announce_fallback", "fallback_notice",
           "CUSTOM_FORCES_COST",
           "FORCE_TYPE", "CONTACT_FORCE_TYPE",
           # the native rigid-dipole integrator (omm_magnets.native.integrator)
           "native_rigid_dipole_integrator", "Dissipation", "TableFriction",
           "ContactDamping", "fastest_platform", "INTEGRATOR_TYPE", "ring_neighbour_constraints"]

FORCE_TYPE = "MagnetDipoleForce"
DEFAULT_PARAMETER = "k_dip"
CONTACT_FORCE_TYPE = "MagnetHertzContactForce"
#: Pair search of the contact force: all pairs below this many spheres, the kernel's threads above the other.
# The contact search gained nothing from a second thread up to 10,000 spheres on the ring (0.8-1.1x: it is a few
# per cent of a step, and the per-thread force buffers cross cores): one thread below 20,000 spheres.
ALL_PAIRS_BELOW, THREADS_ABOVE = 200, 20000

#: Environment variable capping the instruction set of the kernels (read by the library when a kernel first runs):
#: ``avx512`` (the default: the widest the CPU has), ``avx2`` or ``portable`` (plain C++). It lets a machine with
#: AVX-512 run, and test, the paths that a machine without it runs. ``OMM_MAGNETS_NO_AVX512`` (any value) is the
#: older spelling of ``portable``.
SIMD_VARIABLE, SIMD_LEVELS = "OMM_MAGNETS_SIMD", ("avx512", "avx2", "portable")

#: What falling back to the custom forces costs, from a measurement: ``benchmarks/fallback_cost.py`` (``omm-magnets
#: bench ring --threads 1``, the native kernels and step against the custom forces on the CPU platform and the
#: CustomIntegrator, 5 paired alternating rounds: medians of the ratios 111x at N = 20, 66x at N = 100, on a shared
#: 2-core AMD EPYC with AVX2 and no AVX-512, load 5-9; benchmarks/fallback_cost.json, docs/native_integrator.md,
#: "When the plugin is unavailable").
CUSTOM_FORCES_COST = "stepping about 65-110x slower (ring of 20-100 spheres, one thread, measured on an AVX2 AMD EPYC)"

_lock = threading.Lock()
_loaded: dict = {}          # "path" -> library loaded into this process, or "error" -> why it cannot be
_announced: list = []       # the fallback notice, once printed in this process


def simd_level() -> str:
    """``$OMM_MAGNETS_SIMD`` checked: one of :data:`SIMD_LEVELS`, or "" where unset (the widest the CPU has).

    Raises :class:`~omm_magnets.errors.InputError` naming the variable for any other value."""
    level = os.environ.get(SIMD_VARIABLE, "").strip()
    require(level in ("",) + SIMD_LEVELS, SIMD_VARIABLE,
            f"one of {', '.join(SIMD_LEVELS)} (the widest instruction set of the native kernels), or unset", level)
    return level


def _library_answer(name: str) -> str | None:
    """The string the loaded plugin's exported C function ``name`` returns, or None (not loaded, no such export)."""
    if "path" not in _loaded:
        return None
    function = getattr(ctypes.CDLL(_loaded["path"]), name, None)
    if function is None:
        return None
    function.restype = ctypes.c_char_p
    return function().decode()


def kernel_instruction_set(features=None, machine=None) -> str:
    """The instruction set the dipole and contact kernels of the loaded plugin run with: ``"avx512"``, ``"avx2"`` or
    ``"portable"`` (the names of :data:`SIMD_LEVELS`).

    The library decides it when a kernel first runs; where it says (an exported ``ommMagnetsSimdPath``), its answer
    is taken. Else (or where ``features``/``machine`` are given) this is the rule of ``useAvx512``/``useAvx2`` in
    magnet_plugin.h: the widest of AVX-512 (``AVX512F``), AVX2 with FMA (``AVX2``, ``FMA3``), or plain C++ that the
    CPU has (``features``, default :func:`~omm_magnets.native.platforms.instruction_sets`) and
    :func:`simd_level` allows; plain C++ off x86-64 (``machine``, default :func:`platform.machine`).
    """
    ceiling = "portable" if os.environ.get("OMM_MAGNETS_NO_AVX512") is not None else (simd_level() or "avx512")
    if features is None and machine is None:
        answer = _library_answer("ommMagnetsSimdPath")
        if answer is not None:
            return answer
    features = set(instruction_sets() if features is None else features)
    machine = (machine or platform.machine()).lower()
    if machine not in ("x86_64", "amd64", "x64"):
        return "portable"
    if "AVX512F" in features and ceiling == "avx512":
        return "avx512"
    if {"AVX2", "FMA3"} <= features and ceiling in ("avx512", "avx2"):
        return "avx2"
    return "portable"


def kernel_build_description() -> str | None:
    """The loaded plugin's own sentence on its vector build (an exported ``ommMagnetsSimdDescription``), or None."""
    return _library_answer("ommMagnetsSimdDescription")


def load_plugin() -> str:
    """Build (if needed) and load the plugin into this process once; returns the library's path.

    Raises :class:`NativeBuildError` with the reason when the compiler, the headers or the build fail, and
    :class:`~omm_magnets.errors.InputError` when ``$OMM_MAGNETS_SIMD`` is set to a level it does not know.
    """
    simd_level()
    with _lock:
        if "path" in _loaded:
            return _loaded["path"]
        if "error" in _loaded:
            raise NativeBuildError(str(_loaded["error"]), _loaded["error"].detail)
        try:
            path, _ = ensure_built()
        except NativeBuildError as error:
            _loaded["error"] = error
            raise
        try:
            openmm.Platform.loadPluginLibrary(str(path))
        except Exception as error:  # OpenMMException from dlopen or a hook: keep the message, fall back
            # dlopen's message repeats the path ("Error loading library P: P: invalid ELF header"): its tail
            first = (str(error).strip().splitlines() or [type(error).__name__])[0].rsplit(": ", 1)[-1]
            _loaded["error"] = NativeBuildError(f"the cached plugin {path} does not load ({first}); delete it to "
                                                f"rebuild", str(error))
            raise _loaded["error"] from error
        _loaded["path"] = str(path)
        return _loaded["path"]


def native_available() -> tuple[bool, str]:
    """``(True, path of the library)`` if the plugin builds and loads here, else ``(False, reason)``."""
    try:
        return True, load_plugin()
    except NativeBuildError as error:
        return False, str(error)


def fallback_notice(reason: str, instead: str = "OpenMM custom forces") -> str:
    """The one line a run prints when the native kernels are not used although it would have used them:
    ``native kernels unavailable (REASON): running INSTEAD, COST`` (the reason's first line, at most 300
    characters; ``omm-magnets doctor`` gives the whole of it)."""
    first = (reason.strip().splitlines() or ["no reason given"])[0]
    first = first if len(first) <= 300 else first[:297] + "..."
    return (f"native kernels unavailable ({first}): running {instead}, {CUSTOM_FORCES_COST}; "
            f"'omm-magnets doctor' says more")


def announce_fallback(reason: str, instead: str = "OpenMM custom forces") -> bool:
    """Print :func:`fallback_notice` on stderr (:func:`~omm_magnets.native.build.notify`), once per process (a sweep
    worker prints it once, not at every point it runs); True where this call printed it."""
    with _lock:
        if _announced:
            return False
        _announced.append(fallback_notice(reason, instead))
    notify(_announced[0])
    return True


def kernel_threads(threads) -> int:
    """The thread count a native kernel is given: ``threads`` (an integer >= 1), or 0 for None (every core the
    process may run on, counted by the kernel)."""
    if threads is None:
        return 0
    require(isinstance(threads, numbers.Integral) and not isinstance(threads, bool) and threads >= 1, "threads",
            "an integer >= 1 (or None: every core)", threads)
    return int(threads)


def force_xml(n, prefactor, parameter=DEFAULT_PARAMETER, name="dipole", group=0, threads=None) -> str:
    """The XML that ``openmm.XmlSerializer`` turns into a ``MagnetDipoleForce`` (see its serialization proxy)."""
    return ('<?xml version="1.0" ?>\n'
            f'<Force type="{FORCE_TYPE}" version="1" forceGroup="{int(group)}" name={quoteattr(name)} '
            f'numSpheres="{int(n)}" prefactor="{float(prefactor)!r}" parameter={quoteattr(parameter)} '
            f'threads="{kernel_threads(threads)}"/>\n')


def native_dipole_force(n, prefactor, parameter=DEFAULT_PARAMETER, *, threads=None) -> openmm.Force:
    """The native all-pairs dipole force, a drop-in for :func:`omm_magnets.forces.dipole_force`.

    Parameters
    ----------
    n : int
        Number of spheres (>= 0): centres ``0..n-1``, orientation particles ``n..2n-1``.
    prefactor : float
        ``k = mu0 |m|^2 / (4 pi)``, mJ mm^3 (any units consistent with the positions); the default value of
        the context global parameter ``parameter``.
    parameter : str
        Name of that global parameter (``"k_dip"``, as in the custom force).
    threads : int, optional
        Threads of the kernel (>= 1; default None: every core this process may use). The rows of the pair
        triangle are dealt out to them in a fixed pattern with a force buffer each, summed in thread order: for a
        given count the result is the same at every call, and it equals the one-thread result to round-off. Below
        10000 pairs (about 142 spheres) the kernel runs on the calling thread only (measured: below that the
        hand-over between cores costs more than half the rows).

    Returns an ``openmm.Force`` (Python sees the base class: ``setForceGroup``, ``setName`` work; the plugin must
    stay loaded, which it does for the life of the process). Raises :class:`NativeBuildError` if the plugin is
    unavailable: call :func:`native_available` first to fall back.
    """
    require(isinstance(n, numbers.Integral) and n >= 0, "n", "an integer >= 0", n)
    require(math.isfinite(prefactor), "prefactor", "a finite number (mJ mm^3)", prefactor)
    require(isinstance(parameter, str) and parameter.isidentifier(), "parameter", "an identifier", parameter)
    load_plugin()
    force = openmm.XmlSerializer.deserialize(force_xml(n, prefactor, parameter, threads=threads))
    force.setName("dipole")
    return force


def contact_force_xml(n, stiffness, contact_distance, clamped=(), name="contact", group=0,
                      all_pairs_below=ALL_PAIRS_BELOW, threads_above=THREADS_ABOVE, threads=None) -> str:
    """The XML that ``openmm.XmlSerializer`` turns into a ``MagnetHertzContactForce``."""
    spheres = "".join(f'<Sphere index="{int(i)}"/>' for i in clamped)
    return ('<?xml version="1.0" ?>\n'
            f'<Force type="{CONTACT_FORCE_TYPE}" version="1" forceGroup="{int(group)}" name={quoteattr(name)} '
            f'numSpheres="{int(n)}" stiffness="{float(stiffness)!r}" contactDistance="{float(contact_distance)!r}" '
            f'stiffnessParameter="k_hertz" distanceParameter="d0" allPairsBelow="{int(all_pairs_below)}" '
            f'threadsAbove="{int(threads_above)}" threads="{kernel_threads(threads)}"><Clamped>{spheres}</Clamped></Force>\n')


def native_contact_force(n, diameter, stiffness, clamped=(), offset=0.0, *, all_pairs_below=ALL_PAIRS_BELOW,
                         threads_above=THREADS_ABOVE, threads=None) -> openmm.Force:
    r"""The native Hertz contact force, a drop-in for :func:`omm_magnets.forces.hertz_contact_force`.

    .. math:: U = \tfrac{2}{5} k\,\delta^{5/2},\quad F = k\,\delta^{3/2},\quad \delta = \max(0,\ d_0 - r)

    over every pair of centres ``0..n-1`` except those whose both spheres are clamped.

    Parameters
    ----------
    n : int
        Number of spheres (>= 0); particles ``n..`` (orientation, slots) are not touched.
    diameter : float
        ``2a``, mm.
    stiffness : float
        Hertz constant ``k``, N / mm^1.5: the default of the global parameter ``k_hertz``.
    clamped : sequence of int
        Clamped spheres (in ``0..n-1``): pairs of two clamped spheres are left out.
    offset : float
        Added to the contact distance, mm: ``d0 = diameter + offset`` is the default of the global parameter ``d0``.
    all_pairs_below, threads_above : int
        Pair search (a Verlet list rebuilt when a sphere has moved 5 % of ``d0``): build the list from all pairs
        below this many spheres, from a cell list above; split the pairs over ``threads`` above ``threads_above``
        spheres (results are exact either way; these only move the cost).
    threads : int, optional
        Threads of the kernel (>= 1; default None: every core), as for :func:`native_dipole_force`.

    Raises :class:`NativeBuildError` if the plugin is unavailable (see :func:`native_available`).
    """
    require(isinstance(n, numbers.Integral) and n >= 0, "n", "an integer >= 0", n)
    require(math.isfinite(diameter) and diameter > 0, "diameter", "a finite number > 0 (mm)", diameter)
    require(math.isfinite(stiffness) and stiffness > 0, "stiffness", "a finite number > 0 (N/mm^1.5)", stiffness)
    require(math.isfinite(offset) and offset >= 0, "offset", "a finite number >= 0 (mm)", offset)
    clamped = sorted({int(i) for i in clamped})
    require(all(0 <= i < n for i in clamped), "clamped", f"sphere indices in 0..{n - 1}", clamped)
    load_plugin()
    xml = contact_force_xml(n, stiffness, diameter + offset, clamped, all_pairs_below=all_pairs_below,
                            threads_above=threads_above, threads=threads)
    force = openmm.XmlSerializer.deserialize(xml)
    force.setName("contact")
    return force


# The native integrator lives in its own module (it imports load_plugin from here).
from omm_magnets.native.integrator import (  # noqa: E402
    INTEGRATOR_TYPE, ContactDamping, Dissipation, TableFriction, fastest_platform,
    native_rigid_dipole_integrator, ring_neighbour_constraints)
