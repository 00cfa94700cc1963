r"""The OpenMM forces of a magnet assembly, in OpenMM's internal units (mm, ms, g; energy mJ, force N).

Particle layout, shared with :mod:`omm_magnets.integrators`: for ``n`` spheres, particles ``0..n-1`` are the
centres, ``n..2n-1`` the *orientation particles* (position = unit dipole vector, velocity = angular velocity) and,
when a dissipative force is present, ``2n..3n-1`` are *slot particles* that receive a copy of the centre
positions while the centres' positions temporarily hold their velocities (see :mod:`omm_magnets.integrators`).

Every pairwise term is a ``CustomCompoundBondForce`` or ``CustomBondForce`` over all pairs: both are evaluated in
double precision on the CPU platform (a ``CustomNonbondedForce`` is not), and there is no cutoff.
"""
from __future__ import annotations

import itertools

import openmm

DIPOLE_ENERGY = (
    "k_dip*(mimj - 3*mir*mjr/r^2)/r^3;"
    "r = distance(p1, p2);"
    "mimj = x3*x4 + y3*y4 + z3*z4;"
    "mir = x3*(x2-x1) + y3*(y2-y1) + z3*(z2-z1);"
    "mjr = x4*(x2-x1) + y4*(y2-y1) + z4*(z2-z1)"
)


def all_pairs(n, skip=()):
    """Pairs ``(i, j)``, ``i < j``, leaving out pairs whose both members are in ``skip``."""
    skip = set(skip)
    return [(i, j) for i, j in itertools.combinations(range(n), 2) if not (i in skip and j in skip)]


def dipole_force(n, prefactor, scales=None):
    r"""All-pairs point-dipole interaction.

    .. math:: U = k \sum_{i<j} \left[\frac{\hat m_i\cdot\hat m_j}{r^3} - 3\frac{(\hat m_i\cdot r)(\hat m_j\cdot r)}{r^5}\right]

    Parameters
    ----------
    n : int
        Number of spheres.
    prefactor : float
        ``k = mu0 |m|^2 / (4 pi)``, mJ mm^3, of the reference sphere.
    scales : (n,) sequence, optional
        ``s_i = |m_i| / |m|`` of spheres with their own moments: each pair then has ``k_ij = k s_i s_j`` (a
        per-bond parameter), and a pair with a non-magnetic sphere (``s = 0``) no bond.
    """
    if scales is None:
        force = openmm.CustomCompoundBondForce(4, DIPOLE_ENERGY)
        force.addGlobalParameter("k_dip", prefactor)
        for i, j in all_pairs(n):
            force.addBond([i, j, n + i, n + j], [])
    else:
        force = openmm.CustomCompoundBondForce(4, DIPOLE_ENERGY.replace("k_dip", "k_pair"))
        force.addPerBondParameter("k_pair")
        for i, j in all_pairs(n):
            if scales[i] * scales[j] != 0:
                force.addBond([i, j, n + i, n + j], [prefactor * scales[i] * scales[j]])
    force.setName("dipole")
    return force


def pair_hertz_scale(radii, reference_radius, i, j) -> float:
    """``sqrt(R*_ij / R*)``: a Hertz constant ``(4/3) E* sqrt(R*)`` of spheres ``i``, ``j`` over the reference
    pair's (``R* = a/2``), with ``R*_ij = a_i a_j / (a_i + a_j)`` (any length unit, the same for both)."""
    return (2.0 * radii[i] * radii[j] / ((radii[i] + radii[j]) * reference_radius)) ** 0.5


def hertz_contact_force(n, diameter, stiffness, clamped=(), offset=0.0, radii=None):
    r"""Hertz contact between every pair of spheres.

    .. math:: U = \tfrac{2}{5} k\,\delta^{5/2},\quad F = k\,\delta^{3/2},\quad \delta = \max(0,\ d_0 - r)

    Parameters
    ----------
    diameter : float
        ``2a``, mm.
    stiffness : float
        Hertz constant ``k``, N / mm^1.5.
    offset : float
        Added to the contact distance ``d0 = 2a + offset``, mm; a positive offset lets a loaded contact rest at
        exactly ``2a`` (see the ring scene).
    radii : (n,) sequence, optional
        Each sphere's radius, mm: pair ``i, j`` then touches at ``d0 = a_i + a_j + offset`` with the constant
        ``k sqrt(R*_ij / R*)`` (:func:`pair_hertz_scale`; ``diameter`` is the reference pair's ``2a``).
    """
    if radii is None:
        force = openmm.CustomBondForce("0.4*k_hertz*max(0, d0 - r)^2.5")
        force.addGlobalParameter("k_hertz", stiffness)
        force.addGlobalParameter("d0", diameter + offset)
        for i, j in all_pairs(n, skip=clamped):
            force.addBond(i, j, [])
    else:
        force = openmm.CustomBondForce("0.4*k_pair*max(0, d0_pair - r)^2.5")
        force.addPerBondParameter("k_pair")
        force.addPerBondParameter("d0_pair")
        for i, j in all_pairs(n, skip=clamped):
            force.addBond(i, j, [stiffness * pair_hertz_scale(radii, 0.5 * diameter, i, j),
                                 radii[i] + radii[j] + offset])
    force.setName("contact")
    return force


def _external_force(name, expression, parameters, particles, per_particle=None):
    """A ``CustomExternalForce`` named ``name`` with global ``parameters`` acting on ``particles``; or, with
    ``per_particle`` (one row of values per particle, in the order of ``parameters``), with those as per-particle
    parameters."""
    force = openmm.CustomExternalForce(expression)
    if per_particle is None:
        for parameter, value in parameters.items():
            force.addGlobalParameter(parameter, float(value))
        for i in particles:
            force.addParticle(i, [])
    else:
        for parameter in parameters:
            force.addPerParticleParameter(parameter)
        for i, values in zip(particles, per_particle):
            force.addParticle(i, [float(v) for v in values])
    force.setName(name)
    return force


def gravity_force(n, weight, clamped=(), scales=None):
    """Uniform gravity along -z: ``U = m g z`` for each free centre. ``weight`` is ``m g`` in N; ``scales``
    (optional, one per sphere) ``m_i / m`` of spheres of their own masses."""
    free = [i for i in range(n) if i not in clamped]
    rows = None if scales is None else [(weight * scales[i],) for i in free]
    return _external_force("gravity", "weight*z", {"weight": weight}, free, rows)


def field_force(n, moment_field, scales=None):
    """Uniform external field: ``U = -m . B`` on each orientation particle; ``moment_field = |m| B`` in mJ;
    ``scales`` (optional, one per sphere) ``|m_i| / |m|``."""
    parameters = dict(zip(("mBx", "mBy", "mBz"), moment_field))
    rows = None if scales is None else [tuple(b * scales[i] for b in moment_field) for i in range(n)]
    return _external_force("field", "-(mBx*x + mBy*y + mBz*z)", parameters, range(n, 2 * n), rows)


def table_force(n, radius, stiffness, clamped=(), radii=None):
    r"""Hertz contact of each sphere with the plane ``z = 0``: ``U = (2/5) k_t max(0, a - z)^{5/2}``.

    ``stiffness`` is ``k_t`` in N / mm^1.5 (sphere on a flat of the same material: ``sqrt(2)`` times the pair
    constant). ``radii`` (optional, mm, one per sphere): sphere ``i`` touches at ``z < a_i`` with
    ``k_t sqrt(a_i / a)`` (``k_t`` is ``(4/3) E* sqrt(R*)``, ``R* = a_i`` at a flat).
    """
    free = [i for i in range(n) if i not in clamped]
    rows = None if radii is None else [(stiffness * (radii[i] / radius) ** 0.5, radii[i]) for i in free]
    return _external_force("table", "0.4*k_table*max(0, a_table - z)^2.5",
                           {"k_table": stiffness, "a_table": radius}, free, rows)


def position_copy_force(n):
    """Bilinear coupling ``U = -x_c . x_s``: the force on slot ``s`` equals the position of its centre ``c``."""
    force = openmm.CustomCompoundBondForce(2, "-(x1*x2 + y1*y2 + z1*z2)")
    for i in range(n):
        force.addBond([i, 2 * n + i], [])
    force.setName("position-copy")
    return force


def table_friction_dissipation(n, radius, stiffness, friction_coefficient, mass, clamped=(), radii=None,
                               masses=None):
    r"""Coulomb friction at each sphere's table contact, as the dissipation function of an exact stick-slip kick.

    Evaluated while the centre particle holds the velocity ``v``, the orientation particle the angular
    velocity ``omega`` and the slot particle the true centre position. The contact point is at ``-a z``, so the
    slip is ``s = v + omega x (-a z)`` and an impulse ``J`` at the contact changes it by ``kappa J`` with
    ``kappa = 1/m + a^2/I = 7/(2m)``. Within one step ``dt`` Coulomb's law gives the impulse
    ``J = -min(mu N dt, |s|/kappa) s_hat``: full slip stopping, or sticking exactly. That impulse is
    ``-dt dR/dv`` of

    .. math:: R = \begin{cases} |s|^2 / (2\kappa\,dt) & |s| < s_* \\ \mu N (|s| - s_*/2) & |s| \ge s_* \end{cases},
              \quad s_* = \kappa\,\mu N\,dt,\quad N = k_t \max(0, a - z)^{3/2},

    and ``-dR/d omega = (-a z) x F`` is its torque. Unlike an explicit regularised Coulomb kick this is stable
    for any ``dt`` and leaves no residual slip. The global parameter ``dt_friction`` must equal the time step.

    Parameters
    ----------
    friction_coefficient : float
        Coulomb ``mu`` (dimensionless, >= 0).
    mass : float
        Sphere mass, g (sets ``kappa``).
    radii, masses : (n,) sequences, optional
        Each sphere's radius (mm) and mass (g), both or neither: per-sphere ``a``, ``kappa = 7/(2 m_i)`` and
        ``k_t sqrt(a_i / a)`` (as :func:`table_force`).
    """
    expression = (
        "select(step(s_star - slip), slip2/(2*kappa_f*dt_friction), mu_table*normal*(slip - 0.5*s_star));"
        "s_star = kappa_f*mu_table*normal*dt_friction;"
        "slip = sqrt(slip2 + 1e-300);"
        "slip2 = (x1 - a_f*y2)^2 + (y1 + a_f*x2)^2;"
        "normal = k_table_f*max(0, a_f - z3)^1.5"
    )
    force = openmm.CustomCompoundBondForce(3, expression)
    force.addGlobalParameter("mu_table", friction_coefficient)
    force.addGlobalParameter("dt_friction", 1.0)
    if radii is None:
        force.addGlobalParameter("kappa_f", 3.5 / mass)
        force.addGlobalParameter("k_table_f", stiffness)
        force.addGlobalParameter("a_f", radius)
    else:
        for name in ("kappa_f", "k_table_f", "a_f"):
            force.addPerBondParameter(name)
    for i in range(n):
        if i not in clamped:
            force.addBond([i, n + i, 2 * n + i], [] if radii is None else
                          [3.5 / masses[i], stiffness * (radii[i] / radius) ** 0.5, radii[i]])
    force.setName("table-friction")
    return force


def contact_damping_dissipation(n, diameter, coefficient, clamped=(), offset=0.0, radii=None, masses=None,
                                mass_reference=None):
    r"""Rayleigh dissipation of normal damping at sphere-sphere contacts (Tsuji-Hertz form).

    Evaluated while centres hold velocities and slots hold positions (Lepton reads a definition only from
    the ones after it, hence the order of the expression; ``select`` keeps the infinite slope of
    ``delta^{1/4}`` at first touch out of the unused slot forces):

    .. math:: R = \tfrac12\, c\,\delta^{1/4} v_n^2,\quad v_n = (v_j - v_i)\cdot\hat n,\quad
              \delta = \max(0, d_0 - |s_j - s_i|)

    With ``c = alpha sqrt(m* k)`` the coefficient of restitution depends on ``alpha`` only
    (see :mod:`omm_magnets.restitution`). ``coefficient`` is ``c`` in internal units. ``radii`` and ``masses``
    (optional, mm and g, one per sphere): pair ``i, j`` then touches at ``a_i + a_j + offset`` with
    ``c sqrt((m*_ij / m*) (k_ij / k))``, ``m*_ij = m_i m_j / (m_i + m_j)``, ``m* = m/2`` and ``k_ij / k`` of
    :func:`pair_hertz_scale` (``diameter`` and ``mass_reference``: the reference sphere's ``2a`` and ``m``, g).
    """
    expression = (
        "0.5*c_damp*select(step(d0_damp - r), (d0_damp - r)^0.25, 0)*vn^2;"
        "vn = ((x2-x1)*(x4-x3) + (y2-y1)*(y4-y3) + (z2-z1)*(z4-z3))/r;"
        "r = distance(p3, p4)"
    )
    force = openmm.CustomCompoundBondForce(4, expression)
    if radii is None:
        force.addGlobalParameter("c_damp", coefficient)
        force.addGlobalParameter("d0_damp", diameter + offset)
    else:
        force.addPerBondParameter("c_damp")
        force.addPerBondParameter("d0_damp")
        reference_mass = masses[0] if mass_reference is None else mass_reference
    for i, j in all_pairs(n, skip=clamped):
        if radii is None:
            force.addBond([i, j, 2 * n + i, 2 * n + j], [])
        else:
            reduced = masses[i] * masses[j] / (masses[i] + masses[j]) / (0.5 * reference_mass)
            force.addBond([i, j, 2 * n + i, 2 * n + j],
                          [coefficient * (reduced * pair_hertz_scale(radii, 0.5 * diameter, i, j)) ** 0.5,
                           radii[i] + radii[j] + offset])
    force.setName("contact-damping")
    return force


#: The global parameter of a time-dependent field: the time (ms) at which the forces are evaluated. Both integrators
#: advance it to ``t + dt`` before the end-of-step force evaluation (the CustomIntegrator by a computeGlobal step, the
#: native step in its kernel), so the field enters the velocity Verlet step at the times its positions have.
FIELD_TIME = "field_time"


def rotating_field_force(n, moment_amplitude, angular_frequency, first, second, scales=None):
    r"""A uniform field turning in a plane: ``U = -m . B(t)``, ``B(t) = B (cos(w t) e1 + sin(w t) e2)``.

    Parameters
    ----------
    moment_amplitude : float
        ``|m| B``, mJ (the reference sphere's moment; ``scales`` ``|m_i|/|m|`` per sphere, optional).
    angular_frequency : float
        ``w = 2 pi f``, rad/ms.
    first, second : 3-sequences
        Orthonormal ``e1``, ``e2``: the field's direction at ``t = 0`` and a quarter turn later.
    """
    expression = (f"-s_field*mB_rot*(cos(w_field*{FIELD_TIME})*(e1x*x1 + e1y*y1 + e1z*z1)"
                  f" + sin(w_field*{FIELD_TIME})*(e2x*x1 + e2y*y1 + e2z*z1))")
    force = openmm.CustomCompoundBondForce(1, expression)
    force.addGlobalParameter(FIELD_TIME, 0.0)
    for name, value in (("mB_rot", moment_amplitude), ("w_field", angular_frequency),
                        *zip(("e1x", "e1y", "e1z"), first), *zip(("e2x", "e2y", "e2z"), second)):
        force.addGlobalParameter(name, float(value))
    return _field_on_orientations(force, n, scales)


def _field_on_orientations(force, n, scales):
    """``force`` (a one-particle ``CustomCompoundBondForce`` with ``s_field`` in its expression) on each sphere's
    orientation particle, scaled by ``|m_i| / |m|`` (``scales``; a non-magnetic sphere, scale 0, gets no bond)."""
    force.addPerBondParameter("s_field")
    for i in range(n):
        scale = 1.0 if scales is None else float(scales[i])
        if scale != 0:
            force.addBond([n + i], [scale])
    force.setName("field")
    return force


def tabulated_field_force(n, start, end, moment_fields, scales=None):
    r"""A uniform field read from a table: ``U = -m . B(t)``, each component the natural cubic spline through
    evenly spaced samples on ``[start, end]`` (ms; OpenMM's ``Continuous1DFunction``, zero outside it).

    ``moment_fields`` is ``(k, 3)``: ``|m| B`` (mJ) at the ``k >= 2`` sample times; ``scales`` as
    :func:`rotating_field_force`.
    """
    expression = f"-s_field*(mBx_tab({FIELD_TIME})*x1 + mBy_tab({FIELD_TIME})*y1 + mBz_tab({FIELD_TIME})*z1)"
    force = openmm.CustomCompoundBondForce(1, expression)
    force.addGlobalParameter(FIELD_TIME, 0.0)
    for k, name in enumerate(("mBx_tab", "mBy_tab", "mBz_tab")):
        force.addTabulatedFunction(name, openmm.Continuous1DFunction([float(v) for v in moment_fields[:, k]],
                                                                     float(start), float(end)))
    return _field_on_orientations(force, n, scales)


def wall_force(n, point, normal, radius, stiffness, clamped=(), radii=None, index=0):
    r"""Hertz contact of each sphere with the plane through ``point`` (mm) of unit ``normal`` (towards the spheres):
    ``U = (2/5) k_w max(0, a - d)^{5/2}``, ``d = (x - p) . n``. ``stiffness`` is ``k_w`` (N/mm^1.5) of the reference
    sphere, ``radius`` its ``a`` (mm); ``radii`` (optional, mm) each sphere's, with ``k_w sqrt(a_i / a)``.
    ``index`` names the plane's parameters (one force per wall)."""
    free = [i for i in range(n) if i not in clamped]
    a = [radius] * n if radii is None else list(radii)
    w = f"_w{index}"
    expression = (f"0.4*k{w}*max(0, a{w} - ((x - px{w})*nx{w} + (y - py{w})*ny{w} + (z - pz{w})*nz{w}))^2.5")
    force = openmm.CustomExternalForce(expression)
    for name, value in zip(("px", "py", "pz", "nx", "ny", "nz"), (*point, *normal)):
        force.addGlobalParameter(name + w, float(value))
    force.addPerParticleParameter("k" + w)
    force.addPerParticleParameter("a" + w)
    for i in free:
        force.addParticle(i, [stiffness * (a[i] / radius) ** 0.5, a[i]])
    force.setName("wall")
    return force
