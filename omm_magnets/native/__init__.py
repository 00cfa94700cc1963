r"""A native OpenMM plugin for the all-pairs dipole force (C++, multi-threaded, CPU and Reference platforms).

``MagnetDipoleForce`` computes exactly what :func:`omm_magnets.forces.dipole_force` computes, for centres
``0..n-1`` and orientation particles ``n..2n-1`` (position = dipole direction :math:`\hat m_i`):

.. math:: U = k \sum_{i<j} \left[\frac{\hat m_i\cdot\hat m_j}{r^3} - 3\frac{(\hat m_i\cdot r)(\hat m_j\cdot r)}{r^5}\right]

with forces ``-dU/dr`` on the centres and ``-dU/dm`` on the orientation particles, in double precision, no cutoff,
the pairs split over the CPU platform's threads. ``k`` is the context global parameter ``k_dip`` (the same name as
the custom force's), so ``context.setParameter("k_dip", k)`` changes it.

The plugin has no SWIG wrapper. The library is compiled on first use (see :mod:`omm_magnets.native.build`),
loaded with ``openmm.Platform.loadPluginLibrary`` (which runs its ``registerKernelFactories``; its serialization
proxy registers itself when the library loads), and the Force is created by deserialising its XML with
``openmm.XmlSerializer``. A System holding the force can be serialised and deserialised once :func:`load_plugin`
has run in the process.

Usage::

    ok, reason = native_available()
    force = native_dipole_force(n, prefactor) if ok else forces.dipole_force(n, prefactor)
"""
from __future__ import annotations

import math
import numbers
import threading
from xml.sax.saxutils import quoteattr

import openmm

from omm_magnets.errors import require
from omm_magnets.native.build import NativeBuildError, ensure_built

__all__ = ["native_available", "native_dipole_force", "load_plugin", "NativeBuildError", "FORCE_TYPE"]

FORCE_TYPE = "MagnetDipoleForce"
DEFAULT_PARAMETER = "k_dip"

_lock = threading.Lock()
_loaded: dict = {}          # "path" -> library loaded into this process, or "error" -> why it cannot be


def load_plugin() -> str:
    """Build (if needed) and load the plugin into this process once; returns the library's path.

    Raises :class:`NativeBuildError` with the reason when the compiler, the headers or the build fail.
    """
    with _lock:
        if "path" in _loaded:
            return _loaded["path"]
        if "error" in _loaded:
            raise NativeBuildError(_loaded["error"])
        try:
            path, _ = ensure_built()
            openmm.Platform.loadPluginLibrary(str(path))
        except NativeBuildError as error:
            _loaded["error"] = str(error)
            raise
        except Exception as error:  # OpenMMException from dlopen or a hook: keep the message, fall back
            _loaded["error"] = f"loading the plugin failed: {error}"
            raise NativeBuildError(_loaded["error"]) from error
        _loaded["path"] = str(path)
        return _loaded["path"]


def native_available() -> tuple[bool, str]:
    """``(True, path of the library)`` if the plugin builds and loads here, else ``(False, reason)``."""
    try:
        return True, load_plugin()
    except NativeBuildError as error:
        return False, str(error)


def force_xml(n, prefactor, parameter=DEFAULT_PARAMETER, name="dipole", group=0) -> str:
    """The XML that ``openmm.XmlSerializer`` turns into a ``MagnetDipoleForce`` (see its serialization proxy)."""
    return ('<?xml version="1.0" ?>\n'
            f'<Force type="{FORCE_TYPE}" version="1" forceGroup="{int(group)}" name={quoteattr(name)} '
            f'numSpheres="{int(n)}" prefactor="{float(prefactor)!r}" parameter={quoteattr(parameter)}/>\n')


def native_dipole_force(n, prefactor, parameter=DEFAULT_PARAMETER) -> openmm.Force:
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

    Returns an ``openmm.Force`` (Python sees the base class: ``setForceGroup``, ``setName`` work; the plugin must
    stay loaded, which it does for the life of the process). Raises :class:`NativeBuildError` if the plugin is
    unavailable: call :func:`native_available` first to fall back.
    """
    require(isinstance(n, numbers.Integral) and n >= 0, "n", "an integer >= 0", n)
    require(math.isfinite(prefactor), "prefactor", "a finite number (mJ mm^3)", prefactor)
    require(isinstance(parameter, str) and parameter.isidentifier(), "parameter", "an identifier", parameter)
    load_plugin()
    force = openmm.XmlSerializer.deserialize(force_xml(n, prefactor, parameter))
    force.setName("dipole")
    return force
