"""The exact geometries of touching spheres (:mod:`omm_magnets.systems.geometry`, ``helix``, ``lattice``) against
truth that does not share their code: chord lengths in closed form, the circumradius of three consecutive centres
from Heron's formula, neighbour counts by scipy's k-d tree, the symmetries of each structure actually applied
(rotations, reflections, the screw of the helix, the hexagonal point group), the lattice's shells counted by an
exact enumeration of Eisenstein integers written here, and the helix tangent by a central difference of the curve.

All lengths in units of the sphere radius ``a`` (touching centres are 2 apart)."""
from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from omm_magnets.systems.geometry import project_ring, ring_of_spheres, straight_chain
from omm_magnets.systems.helix import contact_helix, finite_helix, helix_directions, helix_positions
from omm_magnets.systems.lattice import ROW_SPACING, lattice_disc, lattice_patch


def _pair_distances(x):
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    i, j = np.triu_indices(len(x), 1)
    return i, j, d[i, j]


def _same_point_set(a, b, tol):
    """Every point of ``a`` has a point of ``b`` within ``tol`` and the sets have the same size."""
    if len(a) != len(b):
        return False
    dist, _ = cKDTree(b).query(a)
    return bool(dist.max() < tol)


# ---------------------------------------------------------------------------------------------------- the ring
@pytest.mark.parametrize("n", [2, 3, 5, 12, 40])
def test_ring_chords_are_the_closed_form_for_every_pair(n):
    """A regular polygon of circumradius ``R`` has chords ``|x_i - x_j| = 2 R sin(pi |i - j| / N)``; with
    ``R = a csc(pi/N)`` the neighbour chord is the contact distance 2 and no pair is closer (a packing).
    1e-12: rounding of cos/sin at radii up to ~13."""
    x, _ = ring_of_spheres(n)
    radius = 1.0 / math.sin(math.pi / n)
    i, j, d = _pair_distances(x)
    closed_form = 2 * radius * np.abs(np.sin(np.pi * (j - i) / n))
    assert d == pytest.approx(closed_form, abs=1e-12)
    assert d.min() == pytest.approx(2.0, abs=1e-12)
    assert np.linalg.norm(x, axis=1) == pytest.approx(np.full(n, radius), rel=1e-14)


def test_ring_circumradius_from_herons_formula_of_three_neighbours():
    """The circle through three consecutive centres has radius ``abc / (4 K)`` with the triangle's area ``K`` from
    Heron's formula: a second closed form of the circumradius ``a / sin(pi/N)`` that never uses the angle.
    Spacing 2.5 (not touching) to exercise ``spacing``; 1e-10: Heron's cancellation at N = 60 (flat triangles)."""
    for n in (3, 7, 24, 60):
        x, _ = ring_of_spheres(n, spacing=2.5)
        p, q, r = x[0], x[1], x[2]
        a, b, c = np.linalg.norm(q - p), np.linalg.norm(r - q), np.linalg.norm(r - p)
        s = (a + b + c) / 2
        area = math.sqrt(s * (s - a) * (s - b) * (s - c))
        assert a * b * c / (4 * area) == pytest.approx(1.25 / math.sin(math.pi / n), rel=1e-10)


@pytest.mark.parametrize("n", [3, 8, 13])
def test_ring_is_symmetric_under_its_dihedral_group(n):
    """Symmetry of the ring: a rotation by ``2 pi / N`` about ``z`` maps sphere ``k`` onto ``k + 1``, centre and
    tangent dipole both; the reflection ``y -> -y`` maps the centres onto themselves and reverses every dipole's
    sense of circulation (``k -> -k``, dipole ``(-u_x, u_y)`` reflected then negated). 1e-12: rounding."""
    x, u = ring_of_spheres(n)
    turn = Rotation.from_euler("z", 2 * math.pi / n)
    assert turn.apply(x) == pytest.approx(np.roll(x, -1, axis=0), abs=1e-12)
    assert turn.apply(u) == pytest.approx(np.roll(u, -1, axis=0), abs=1e-12)
    mirror = np.diag([1.0, -1.0, 1.0])
    image = np.roll(x[::-1], 1, axis=0)                       # sphere k -> sphere -k
    assert x @ mirror == pytest.approx(image, abs=1e-12)
    assert -(u @ mirror) == pytest.approx(np.roll(u[::-1], 1, axis=0), abs=1e-12)


def test_ring_dipoles_are_unit_tangents_circulating_counter_clockwise():
    """Each dipole is perpendicular to its radius (``u . x = 0``), in the plane, of unit length, and ``x cross u``
    points along ``+z`` (counter-clockwise); it is the direction of the next centre minus the previous one (the
    polygon's own tangent, central difference of the vertices). 1e-12: rounding."""
    x, u = ring_of_spheres(9)
    assert np.einsum("ij,ij->i", x, u) == pytest.approx(np.zeros(9), abs=1e-12)
    assert np.linalg.norm(u, axis=1) == pytest.approx(np.ones(9), abs=1e-14)
    assert np.all(np.cross(x, u)[:, 2] > 0) and np.abs(u[:, 2]).max() == 0.0
    chord = np.roll(x, -1, axis=0) - np.roll(x, 1, axis=0)
    assert u == pytest.approx(chord / np.linalg.norm(chord, axis=1)[:, None], abs=1e-12)


def test_small_rings_are_the_regular_polygons_in_closed_form():
    """Analytic special cases: ``N = 2`` is a touching pair (``R = 1``), ``N = 3`` the equilateral triangle
    (``R = 2/sqrt3``), ``N = 4`` the square (``R = sqrt2``, diagonal ``2 sqrt2``), ``N = 6`` the hexagon whose
    circumradius equals its side (``R = 2``). 1e-14: rounding."""
    assert np.linalg.norm(ring_of_spheres(2)[0], axis=1) == pytest.approx([1.0, 1.0], rel=1e-14)
    assert np.linalg.norm(ring_of_spheres(3)[0], axis=1) == pytest.approx([2 / math.sqrt(3)] * 3, rel=1e-14)
    square = ring_of_spheres(4)[0]
    assert np.linalg.norm(square[0] - square[2]) == pytest.approx(2 * math.sqrt(2), rel=1e-14)
    assert np.linalg.norm(ring_of_spheres(6)[0], axis=1) == pytest.approx([2.0] * 6, rel=1e-14)


def test_projecting_a_dilated_ring_returns_the_touching_ring_by_symmetry():
    """``project_ring`` of a regular ring dilated by 1 % and turned: by symmetry the nearest closed ring with every
    chord 2 is the regular touching ring of the same orientation (the least-norm step of a symmetric problem is
    radial), so the result is :func:`ring_of_spheres` turned by the same angle; a ring that already touches is a
    fixed point. 1e-12: Gauss-Newton converges quadratically, 20 steps."""
    n, angle = 10, 0.3
    x, _ = ring_of_spheres(n)
    turn = Rotation.from_euler("z", angle)
    start = turn.apply(1.01 * x) + np.array([0.0, 0.0, 0.7])    # z is kept
    projected = project_ring(start)
    expected = turn.apply(x) + np.array([0.0, 0.0, 0.7])
    assert projected == pytest.approx(expected, abs=1e-12)
    assert project_ring(x) == pytest.approx(x, abs=1e-14)


# ------------------------------------------------------------------------------------------------- the chain
def test_straight_chain_distances_are_the_exact_multiples_of_the_spacing():
    """Sphere ``i`` and ``j`` of a straight chain are the closed form ``spacing |i - j|`` apart,
    the centroid is the origin, every dipole is the unit axis, along any axis given unnormalised.
    1e-12: rounding of the normalised axis."""
    axis = np.array([1.0, -2.0, 2.0])                          # |axis| = 3
    x, u = straight_chain(7, spacing=2.2, axis=axis)
    i, j, d = _pair_distances(x)
    assert d == pytest.approx(2.2 * (j - i), abs=1e-12)
    assert x.mean(axis=0) == pytest.approx(np.zeros(3), abs=1e-14)
    assert u == pytest.approx(np.tile(axis / 3, (7, 1)), abs=1e-15)
    assert np.cross(x, axis) == pytest.approx(np.zeros((7, 3)), abs=1e-12)   # every centre on the axis


def test_straight_chain_is_symmetric_under_inversion_through_its_centre():
    """Symmetry: inversion ``x -> -x`` maps the chain onto itself with the order reversed (sphere ``k`` onto
    ``n - 1 - k``), for odd and even ``n``. Exact: the centres are symmetric multiples of the spacing."""
    for n in (1, 4, 9):
        x, _ = straight_chain(n)
        assert -x == pytest.approx(x[::-1], abs=1e-15)


# ------------------------------------------------------------------------------------------------- the helix
@pytest.mark.parametrize("n_per_turn", [2, 5, 11])
def test_helix_is_invariant_under_its_screw(n_per_turn):
    """Screw symmetry: a turn by the twist ``theta`` about ``z`` followed by a rise ``h`` along it maps sphere
    ``k`` onto ``k + 1``, centres and dipoles (both the tangent pitch and another), for every ``k``.
    1e-12: rounding of ``k theta`` up to k = 40."""
    helix = contact_helix(n_per_turn)
    p = 41
    screw = Rotation.from_euler("z", helix.twist)
    x = helix_positions(helix, p)
    assert screw.apply(x[:-1]) + [0.0, 0.0, helix.rise] == pytest.approx(x[1:], abs=1e-12)
    for pitch in (None, 0.4):
        u = helix_directions(helix, p, pitch)
        assert screw.apply(u[:-1]) == pytest.approx(u[1:], abs=1e-12)


@pytest.mark.parametrize("n_per_turn", [3, 6, 10])
def test_helix_interior_spheres_touch_exactly_six_neighbours(n_per_turn):
    """The contact helix is the triangular sheet rolled up: a sphere far from the ends touches exactly six
    others, ``k +- 1, k +- N, k +- (N + 1)``, counted by scipy's k-d tree (an independent neighbour search, not the
    chord formula), and no pair is closer than contact. 1e-9: the contacts are exact to rounding, the next-nearest
    pairs are at least 1e-3 farther (measured)."""
    x, _ = finite_helix(n_per_turn, 6 * (n_per_turn + 1))
    tree = cKDTree(x)
    pairs = tree.query_pairs(2.0 + 1e-9, output_type="ndarray")
    assert np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1).min() > 2.0 - 1e-9
    degree = Counter(pairs.ravel().tolist())
    m = n_per_turn + 1
    for k in range(m, len(x) - m):
        neighbours = {j for pair in pairs for j in pair if k in pair and j != k}
        assert degree[k] == 6 and neighbours == {k + s * d for s in (1, -1) for d in (1, n_per_turn, m)}


def test_boerdijk_coxeter_helix_is_a_stack_of_regular_tetrahedra():
    """``N = 2`` is the Boerdijk-Coxeter helix: any four consecutive spheres form a regular tetrahedron (all six
    distances 2), whose volume is the closed form ``edge^3 / (6 sqrt2)``, by the triple product. 1e-12: rounding."""
    x, _ = finite_helix(2, 12)
    for k in range(len(x) - 3):
        four = x[k:k + 4]
        _, _, d = _pair_distances(four)
        assert d == pytest.approx(np.full(6, 2.0), abs=1e-12)
        volume = abs(np.dot(four[1] - four[0], np.cross(four[2] - four[0], four[3] - four[0]))) / 6
        assert volume == pytest.approx(8 / (6 * math.sqrt(2)), rel=1e-12)


def test_helix_tangent_dipoles_are_the_central_difference_of_the_curve():
    """The tangent pitch: the dipoles with ``pitch=None`` are the unit tangent of the continuous helix
    ``(R cos s theta, R sin s theta, s h)`` at ``s = k``, here by a central difference of that curve written in the
    test (step 1e-5: truncation ``O(1e-10)``), and :attr:`tangent_pitch` is the angle of that tangent out of the
    horizontal plane."""
    helix = contact_helix(7)
    k = np.arange(15, dtype=float)

    def curve(s):
        return np.stack([helix.radius * np.cos(s * helix.twist), helix.radius * np.sin(s * helix.twist),
                         s * helix.rise], axis=1)
    step = 1e-5
    tangent = (curve(k + step) - curve(k - step)) / (2 * step)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    assert helix_directions(helix, 15) == pytest.approx(tangent, abs=1e-9)
    assert math.asin(tangent[0, 2]) == pytest.approx(helix.tangent_pitch, abs=1e-9)


def test_helix_dipoles_of_a_given_pitch_are_horizontal_azimuths_tilted_by_it():
    """With an explicit pitch ``psi`` every dipole is a unit vector perpendicular to its centre's radius, at angle
    ``psi`` out of the horizontal plane (``u_z = sin psi``), turning with the azimuth (``x_h cross u`` along +z):
    the closed form ``u = cos psi e_phi + sin psi e_z`` checked through the angles computed from the vectors.
    ``psi = 0`` is the ring's tangent arrangement, and
    ``psi = pi/2`` puts every dipole along the axis. 1e-12: rounding."""
    helix = contact_helix(4)
    x = helix_positions(helix, 20)
    for psi in (0.0, 0.3, -0.7, math.pi / 2):
        u = helix_directions(helix, 20, psi)
        radial = x.copy()
        radial[:, 2] = 0.0
        assert np.linalg.norm(u, axis=1) == pytest.approx(np.ones(20), abs=1e-14)
        assert np.einsum("ij,ij->i", radial, u) == pytest.approx(np.zeros(20), abs=1e-12)
        assert np.arcsin(u[:, 2]) == pytest.approx(np.full(20, psi), abs=1e-12)
        if abs(psi) < math.pi / 2:
            assert np.all(np.cross(radial, u)[:, 2] > 0)


# ------------------------------------------------------------------------------------------------ the lattice
def _eisenstein_shells(cutoff_sq):
    """Counts of lattice vectors ``a e1 + b e2`` (``e1 = (2, 0)``, ``e2 = (1, sqrt3)``) by squared length
    ``4 (a^2 + a b + b^2)``: the exact enumeration in integers."""
    bound = int(math.isqrt(cutoff_sq)) + 2
    shells = Counter()
    for a in range(-bound, bound + 1):
        for b in range(-bound, bound + 1):
            norm = 4 * (a * a + a * b + b * b)
            if 0 < norm <= cutoff_sq:
                shells[norm] += 1
    return shells


def test_lattice_disc_shells_are_the_exact_eisenstein_counts():
    """The sites of :func:`lattice_disc` grouped by squared distance: the exact answer, an enumeration of the
    norm form ``4 (a^2 + ab + b^2)`` in integers (6 at 4, 6 at 12, 6 at 16, 12 at 28, ...), up to ``r = 15``.
    Squared distances rounded to integers: they are integers to rounding (1e-9)."""
    sites = lattice_disc(15.0)
    r2 = (sites[:, :2] ** 2).sum(axis=1)
    assert np.abs(r2 - np.round(r2)).max() < 1e-9
    counted = Counter(np.round(r2).astype(int).tolist())
    exact = _eisenstein_shells(225)
    assert counted == exact
    assert counted[4] == 6 and counted[12] == 6 and counted[16] == 6 and counted[28] == 12


def test_lattice_disc_has_the_hexagonal_point_symmetry():
    """Symmetry: the disc of sites is mapped onto itself by a rotation of 60 degrees about the origin and by the
    mirrors ``y -> -y`` and ``x -> -x`` (the point group 6mm of the triangular lattice). 1e-9: rounding at r = 12."""
    sites = lattice_disc(12.0, include_origin=True)
    turned = Rotation.from_euler("z", math.pi / 3).apply(sites)
    assert _same_point_set(turned, sites, 1e-9)
    assert _same_point_set(sites * [1, -1, 1], sites, 1e-9)
    assert _same_point_set(sites * [-1, 1, 1], sites, 1e-9)


def test_lattice_patch_touches_with_coordination_six_inside():
    """The rhombic patch of the sheet: nearest neighbours are 2 apart (touching), rows ``sqrt3`` apart; by
    scipy's k-d tree an interior sphere touches six (the triangular lattice's coordination), an acute corner two,
    an obtuse corner three, an edge sphere four, and there are ``3 r c - 2 (r + c) + 1`` contacts in all (the
    count of lattice bonds in an ``r x c`` rhombus, by hand). 1e-9: contacts exact to rounding."""
    rows, columns = 6, 8
    x, u = lattice_patch(rows, columns)
    pairs = cKDTree(x).query_pairs(2.0 + 1e-9, output_type="ndarray")
    assert np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) == pytest.approx(np.full(len(pairs), 2.0),
                                                                                    abs=1e-12)
    assert len(pairs) == 3 * rows * columns - 2 * (rows + columns) + 1
    degree = Counter(pairs.ravel().tolist())
    index = np.arange(rows * columns).reshape(rows, columns)
    assert all(degree[k] == 6 for k in index[1:-1, 1:-1].ravel())
    assert sorted(degree[k] for k in (index[0, 0], index[-1, -1])) == [2, 2]     # the acute corners
    assert sorted(degree[k] for k in (index[0, -1], index[-1, 0])) == [3, 3]     # the obtuse corners
    edges = np.concatenate([index[0, 1:-1], index[-1, 1:-1], index[1:-1, 0], index[1:-1, -1]])
    assert all(degree[k] == 4 for k in edges)
    row_heights = np.unique(np.round(x[:, 1], 12))
    assert np.diff(row_heights) == pytest.approx(np.full(rows - 1, ROW_SPACING), abs=1e-12)
    assert np.all(u == [1.0, 0.0, 0.0])


def test_contact_helix_twist_and_rise_tend_to_the_rolled_sheet():
    """For large ``N`` the contact helix is the triangular sheet rolled along ``C = N b - e`` (``b = (2, 0)`` the
    chain step, ``e = (-1, sqrt3)`` it turned by 120 degrees, ``|C| = 2 sqrt(N^2 + N + 1)``): the chain step's
    components along and across ``C`` give the analytic limits of the twist, ``2 pi (b . C) / |C|^2 =
    pi (2N + 1) / (N^2 + N + 1)``, and of the rise, ``|b x C| / |C| = sqrt3 / sqrt(N^2 + N + 1)``. The curvature
    corrections fall as ``N^-2`` for the rise (measured -3.5e-3, -9.7e-4, -2.5e-4, -6.3e-5 at N = 10, 20, 40, 80:
    each halving of 1/N divides them by 4 to 15 %) and faster for the twist (below 1.5e-4 from N = 10)."""
    rise_misses = []
    for n in (10, 20, 40, 80):
        helix = contact_helix(n)
        root = math.sqrt(n * n + n + 1)
        assert helix.twist == pytest.approx(math.pi * (2 * n + 1) / root**2, rel=1.5e-4)
        rise_misses.append(helix.rise / (math.sqrt(3) / root) - 1)
    assert abs(rise_misses[-1]) < 1e-4
    for coarse, fine in zip(rise_misses, rise_misses[1:]):
        assert coarse / fine == pytest.approx(4.0, rel=0.15)


def test_voronoi_cell_of_a_lattice_site_is_the_regular_hexagon_of_the_primitive_area():
    """scipy's Voronoi tessellation of the disc of sites: the cell of the origin is a regular hexagon with vertices
    at the circumradius ``2 / sqrt3`` of the triangle of neighbours, and its area (the convex hull of its vertices) is
    :data:`AREA_PER_SPHERE` ``= 2 sqrt3``, the primitive cell's, as the lattice's analytic density says.
    1e-12: rounding of Qhull's vertices."""
    from scipy.spatial import ConvexHull, Voronoi
    from omm_magnets.systems.lattice import AREA_PER_SPHERE
    sites = lattice_disc(6.0, include_origin=True)[:, :2]
    diagram = Voronoi(sites)
    origin = int(np.argmin(np.linalg.norm(sites, axis=1)))
    cell = diagram.vertices[diagram.regions[diagram.point_region[origin]]]
    assert len(cell) == 6
    assert np.linalg.norm(cell, axis=1) == pytest.approx(np.full(6, 2 / math.sqrt(3)), abs=1e-12)
    assert ConvexHull(cell).volume == pytest.approx(AREA_PER_SPHERE, rel=1e-12)
    assert AREA_PER_SPHERE == pytest.approx(2 * math.sqrt(3), rel=1e-15)


def test_lattice_patch_is_invariant_under_translation_by_its_lattice_vectors():
    """Translation symmetry of the sheet: shifting the ``rows x columns`` patch by the lattice vector ``(2, 0)``
    (one column) or ``(1, sqrt3)`` (one row) maps all of it but one column, resp. one row, onto sites of the patch,
    and the shifted sites off the patch are exactly the new column (row). 1e-12: rounding of ``sqrt3 j``."""
    rows, columns = 5, 7
    x, _ = lattice_patch(rows, columns)
    for shift, lost in (((2.0, 0.0, 0.0), rows), ((1.0, ROW_SPACING, 0.0), columns)):
        moved = x + shift
        distance, _ = cKDTree(x).query(moved)
        assert np.sum(distance < 1e-12) == len(x) - lost
        assert np.all(distance[distance >= 1e-12] > 1.0)           # the rest are off the patch, not near misses
