r"""Exact rigid-body dynamics of isotropic dipolar spheres as an OpenMM ``CustomIntegrator``.

Each sphere is a centre particle (mass ``m``) plus an *orientation particle* whose position is the unit dipole
vector :math:`\hat m` and whose velocity slot holds the angular velocity :math:`\omega`; its "mass" is the moment
of inertia ``I = (2/5) m a^2``. For an isotropic sphere the equations of motion are exactly

.. math:: \dot r = v,\quad m\dot v = F,\qquad \dot{\hat m} = \omega\times\hat m,\quad I\dot\omega = \hat m\times f_{\hat m},

with ``f_m = -dU/d m_hat`` the force OpenMM computes on the orientation particle. The conservative scheme is
kick-drift-kick (velocity Verlet); the rotational drift is the exact rotation of ``m_hat`` by the angle
``|omega| dt`` about ``omega`` (Rodrigues), so ``|m_hat| = 1`` is kept to round-off. The splitting is symplectic
and second order.

Velocity-dependent forces (table friction, normal damping at contacts) enter as a Rayleigh dissipation function
``R(v, omega; r)`` evaluated by an ordinary force group while the centre particles temporarily *hold their
velocities*, the orientation particles their angular velocities, and slot particles a copy of the true centre
positions (made by a bilinear "copy" force). Its forces ``-dR/dv`` and ``-dR/d omega`` are the friction
force and torque. That kick sits between two half drifts (BAOAB order), so the conservative part keeps its
symmetric splitting.
"""
from __future__ import annotations

import numpy as np
import openmm


def rigid_dipole_integrator(timestep, conservative_groups, copy_group=None, dissipative_group=None,
                            drag_rate=0.0, time_parameter=None):
    """Build the integrator.

    Parameters
    ----------
    timestep : float
        Step, ms (internal units).
    conservative_groups : sequence of int
        Force groups whose forces drive the motion (the physical energy terms).
    copy_group, dissipative_group : int, optional
        Groups of the position-copy force and of the Rayleigh dissipation forces; both or neither.
    drag_rate : float
        Global viscous drag, 1/ms: velocities and angular velocities decay as ``exp(-drag_rate t)``
        (exactly integrated; used to relax structures).
    time_parameter : str, optional
        A context parameter holding the time (ms) of a time-dependent force (:data:`omm_magnets.forces.FIELD_TIME`):
        advanced by ``dt`` after the drift, before the end-of-step force evaluation, so the closing half kick
        (and the next step's opening one, from the same forces) sees the field at ``t + dt``.

    Per-DOF variables set by :func:`set_particle_masks`: ``is_rot`` (1 on orientation particles), ``is_slot``
    (1 on slot particles) and ``kick`` (1 where a degree of freedom may move; 0 for clamps and in-plane locks).
    """
    integrator = openmm.CustomIntegrator(timestep)
    for name in ("is_rot", "is_slot", "kick", "fc", "fd", "xsave", "wn", "s1", "s2"):
        integrator.addPerDofVariable(name, 0.0)
    dissipative = copy_group is not None and dissipative_group is not None

    def half_kick():
        if dissipative:
            # The auxiliary groups must stay out of the motion, and OpenMM allows one force group per
            # computation step, so the conservative force is accumulated group by group.
            integrator.addComputePerDof("fc", "0")
            for group in conservative_groups:
                integrator.addComputePerDof("fc", f"fc + f{group}")
        else:
            # Every group is physical: "f" is one evaluation, which OpenMM caches from the end of one step to
            # the start of the next (per-group sums would evaluate each group twice a step).
            integrator.addComputePerDof("fc", "f")
        integrator.addComputePerDof("v", "v + kick*0.5*dt*((1 - is_rot)*fc + is_rot*cross(x, fc))/m")

    def drift(fraction):
        h = f"({fraction}*dt)"
        integrator.addComputePerDof("wn", "sqrt(dot(v, v))")
        integrator.addComputePerDof("s1", f"select(wn, sin(wn*{h})/wn, {h})")
        integrator.addComputePerDof("s2", f"select(wn, (1 - cos(wn*{h}))/(wn*wn), 0.5*{h}*{h})")
        integrator.addComputePerDof(
            "x", f"is_rot*(x*cos(wn*{h}) + cross(v, x)*s1 + v*dot(v, x)*s2) + (1 - is_rot)*(x + {h}*v)")

    half_kick()
    if dissipative:
        drift(0.5)
        integrator.addComputePerDof("xsave", "x")
        integrator.addComputePerDof("fd", f"f{copy_group}")
        integrator.addComputePerDof("x", "is_slot*fd + (1 - is_slot)*v")
        integrator.addComputePerDof("fd", f"f{dissipative_group}")
        integrator.addComputePerDof("x", "xsave")
        integrator.addComputePerDof("v", "v + select(kick, dt*fd/m, 0)")
        if drag_rate:
            integrator.addComputePerDof("v", f"v*exp(-{drag_rate}*dt)")
        drift(0.5)
    elif drag_rate:
        # the drag acts at mid-step, between two half drifts, as in the dissipative branch: after a full drift it
        # made the motion under forces first order in dt (a body dragged to its steady state sat off it by
        # drag_rate dt / 2: a dipole in a rotating field lagged by sin = 0.49751 for 1/2 at drag dt = 1e-2)
        drift(0.5)
        integrator.addComputePerDof("v", f"v*exp(-{drag_rate}*dt)")
        drift(0.5)
    else:
        drift(1.0)
    if time_parameter:
        integrator.addComputeGlobal(time_parameter, f"{time_parameter} + dt")
    half_kick()
    return integrator


def set_particle_masks(integrator, n_spheres, n_particles, clamped=(), planar=False):
    """Fill ``is_rot``, ``is_slot`` and ``kick`` for the particle layout of :mod:`omm_magnets.forces`.

    ``planar`` locks centres to the xy plane and angular velocities to z (the in-plane scenes); the symmetric
    initial state would stay planar anyway, the lock only removes round-off drift out of the plane.
    """
    n = n_spheres
    is_rot = np.zeros((n_particles, 3))
    is_rot[n:2 * n] = 1.0
    is_slot = np.zeros((n_particles, 3))
    is_slot[2 * n:3 * n] = 1.0
    kick = np.zeros((n_particles, 3))
    kick[:n] = (1.0, 1.0, 0.0) if planar else 1.0
    kick[n:2 * n] = (0.0, 0.0, 1.0) if planar else 1.0
    for i in clamped:
        kick[i] = 0.0
        kick[n + i] = 0.0
    for name, values in (("is_rot", is_rot), ("is_slot", is_slot), ("kick", kick)):
        integrator.setPerDofVariableByName(name, [openmm.Vec3(*row) for row in values])
