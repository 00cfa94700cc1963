"""Energetics (paper section 2, figure 4, section 4b) against closed forms, high-precision sums and a second method."""
from __future__ import annotations

import json
import math

import mpmath
import numpy as np
import pytest

from omm_magnets.theory import energetics as en
from omm_magnets.cli import main as cli_main
from omm_magnets.dipolar import dipole_energy
from omm_magnets.systems.geometry import ring_of_spheres, straight_chain
from omm_magnets.systems.helix import contact_helix, finite_helix, helix_directions, helix_positions
from omm_magnets.systems.lattice import lattice_patch
from omm_magnets.engine import dipole_energy_openmm

K = 4.0 * math.pi / 9.0   # mu0 |m|^2 / 4 pi in E0 a^3


def _mp_pair_sum(positions, directions, dps=30):
    """All-pairs dipole energy in mpmath, written from the pair formula independently of the package."""
    with mpmath.workdps(dps):
        k = 4 * mpmath.pi / 9
        total = mpmath.mpf(0)
        pts = [[mpmath.mpf(c) for c in p] for p in positions]
        dirs = [[mpmath.mpf(c) for c in d] for d in directions]
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                r = [pts[j][c] - pts[i][c] for c in range(3)]
                d2 = sum(c * c for c in r)
                mi_r = sum(dirs[i][c] * r[c] for c in range(3))
                mj_r = sum(dirs[j][c] * r[c] for c in range(3))
                mi_mj = sum(dirs[i][c] * dirs[j][c] for c in range(3))
                total += k * (mi_mj / d2 ** mpmath.mpf(1.5) - 3 * mi_r * mj_r / d2 ** mpmath.mpf(2.5))
        return total


def _mp_ring(n, dps=30):
    """Ring geometry built in mpmath (exact tangent dipoles), for :func:`_mp_pair_sum`."""
    with mpmath.workdps(dps):
        radius = 1 / mpmath.sin(mpmath.pi / n)
        phi = [2 * mpmath.pi * i / n for i in range(n)]
        pos = [[radius * mpmath.cos(p), radius * mpmath.sin(p), 0] for p in phi]
        dirs = [[-mpmath.sin(p), mpmath.cos(p), 0] for p in phi]
    return pos, dirs


def _random_rigid_motion(positions, directions, seed=3):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return positions @ q.T + rng.normal(size=3) * 5.0, directions @ q.T


# ------------------------------------------------------------------------------------------------ chain
def test_infinite_chain_is_minus_pi_zeta3_over_9():
    # independent truth: mpmath nsum of the head-to-tail pair energy -2k/(2j)^3 over one side (= half the field
    # energy of a sphere), to 25 digits
    with mpmath.workdps(30):
        direct = mpmath.nsum(lambda j: -2 * (4 * mpmath.pi / 9) / (2 * j) ** 3, [1, mpmath.inf])
        assert abs(direct - (-mpmath.pi * mpmath.zeta(3) / 9)) < mpmath.mpf(10) ** -25
    assert en.infinite_chain_energy_per_sphere() == pytest.approx(float(direct), rel=1e-15)  # float rounding


@pytest.mark.parametrize("n", [1, 2, 5, 40])
def test_finite_chain_matches_all_pairs_sum(n):
    x, u = straight_chain(n)
    assert en.chain_energy(n) == pytest.approx(dipole_energy(x, u), rel=1e-13, abs=1e-15)  # float64 rounding


def test_finite_chain_approaches_infinite_with_end_correction():
    # U_N - N u_inf = (pi/9)[N zeta(3, N) + zeta(2) - zeta(2, N)] = pi^3/54 - pi/(18 N) + O(N^-2)
    n = 2000
    excess = en.chain_energy(n) - n * en.INFINITE_CHAIN_ENERGY_PER_SPHERE
    assert excess == pytest.approx(math.pi**3 / 54.0 - math.pi / (18.0 * n), abs=1.0 / n**2)  # O(N^-2) left


# ------------------------------------------------------------------------------------------------- ring
def test_ring_closed_forms_triangle_and_square():
    # hand-derived: triangle, 3 pairs at distance 2, m.m = -1/2, tangent-chord angle 60 deg -> -(5/32) k each;
    # square, 4 sides (-3k/16) + 2 diagonals at 2 sqrt 2 with antiparallel perpendicular dipoles (-k/(16 sqrt 2))
    assert en.ring_energy(3) == pytest.approx(-5.0 * math.pi / 24.0, rel=1e-15)
    assert en.ring_energy(4) == pytest.approx(K * (-0.75 - 1.0 / (8.0 * math.sqrt(2.0))), rel=1e-15)


@pytest.mark.parametrize("n", [3, 4, 7, 50])
def test_ring_formula_matches_all_pairs_sum(n):
    x, u = ring_of_spheres(n)
    assert en.ring_energy(n) == pytest.approx(dipole_energy(x, u), rel=1e-13)  # float64 rounding of n^2 terms


@pytest.mark.parametrize("n", [3, 10, 24])
def test_ring_formula_matches_mpmath_pair_sum(n):
    pos, dirs = _mp_ring(n)
    exact = _mp_pair_sum(pos, dirs, dps=30)
    assert abs(en.ring_energy(n, dps=30) - exact) < mpmath.mpf(10) ** -25  # both at 30 digits
    assert float(exact) == pytest.approx(en.ring_energy(n), rel=1e-14)  # float64 path: rounding only


def test_ring_is_invariant_and_every_sphere_equal():
    x, u = ring_of_spheres(9)
    per_sphere = dipole_energy(x, u, per_sphere=True)
    assert np.ptp(per_sphere) < 1e-14  # rotational symmetry of the ring: identical to rounding
    xr, ur = _random_rigid_motion(x, u)
    assert dipole_energy(xr, ur) == pytest.approx(dipole_energy(x, u), rel=1e-13)  # rigid motion: rounding only


def test_ring_excess_series_against_high_precision():
    # the Navot-Euler-Maclaurin series dU_N = A1/N + A3/N^3 + A5/N^5 + A7/N^7 + ..., checked against 40-digit
    # sums: what A1..A5 leave must be the next term A7/N^7 (~2e-12 at N = 60), i.e. the derivation is right
    for n in (60, 120):
        exact = en.ring_excess_energy(n, dps=40)
        residual = float(exact) - float(en.ring_excess_asymptotic(n, 3))
        a7 = -math.pi**9 * (3631 + 8052 * en.ZETA3) / 65318400   # next coefficient of the same expansion
        assert residual == pytest.approx(a7 / n**7, rel=0.05)      # A9/N^9 / (A7/N^7) ~ 1e-3 at N = 60


def test_error_of_paper_asymptote_scales_as_minus_three():
    from omm_magnets.commands.stiffness import stiffness_table, summarise
    summary = summarise(stiffness_table(3, 120))
    # the A5/N^5 correction tilts a fit over N >= 10 by A5/(A3 N^2) ~ 1e-2 at N = 10, averaging to < 0.01
    assert summary["error_exponent"] == pytest.approx(3.0, abs=0.01)
    assert summary["error_prefactor"] == pytest.approx(en.RING_EXCESS_COEFFICIENTS[1], rel=0.02)  # same reason


def test_ftilde_limit_and_paper_value():
    assert en.K_EFF_NATURAL == pytest.approx(en.RING_EXCESS_COEFFICIENTS[0] / math.pi**2, rel=1e-15)
    assert en.K_EFF_NATURAL == pytest.approx(0.239, abs=5e-4)       # paper eq. 2.16 quotes 3 digits
    n = 400   # ftilde - limit = A3 / (pi^2 N^2) + O(N^-4)
    assert float(en.ftilde(n, dps=30)) - en.K_EFF_NATURAL == pytest.approx(
        en.RING_EXCESS_COEFFICIENTS[1] / (math.pi**2 * n**2), rel=1e-3)   # A5 term: relative 1e-5 at N = 400
    assert en.ftilde_circumradius(n) == pytest.approx(en.K_EFF_NATURAL, rel=1e-4)  # same limit, O(N^-2) apart


def test_ring_against_the_two_reference_states():
    # versus the infinite chain the ring costs energy for every N (dU_N > 0) ...
    assert all(en.ring_excess_energy(n) > 0 for n in range(2, 300))
    # ... versus the finite chain: closed forms U_chain(3) = -17 pi / 72 and ring -15 pi / 72: the ring is higher
    assert en.ring_excess_over_finite_chain(3) == pytest.approx(math.pi / 36.0, rel=1e-14)
    # and from N = 4 on it is lower, tending to -pi^3/54 (the chain's two end corrections)
    assert all(en.ring_excess_over_finite_chain(n) < 0 for n in range(4, 300))
    assert en.ring_excess_over_finite_chain(3000) == pytest.approx(-math.pi**3 / 54.0, abs=1e-3)  # O(1/N)


# ------------------------------------------------------------------------------------------ triangular sheet
@pytest.mark.parametrize("row", [1, 2, 3])
def test_bessel_row_sum_matches_direct_mpmath_sum(row):
    # independent: the row's lattice sum itself, by mpmath's nsum (Richardson/Euler-Maclaurin), 25 digits
    with mpmath.workdps(30):
        h = mpmath.sqrt(3) * row
        s = row % 2

        def pair(n):
            x = 2 * n + s
            r2 = x * x + h * h
            return (4 * mpmath.pi / 9) * (1 / r2 ** mpmath.mpf(1.5) - 3 * x * x / r2 ** mpmath.mpf(2.5))

        direct = mpmath.nsum(pair, [-mpmath.inf, mpmath.inf])
    assert en.lattice_row_energy(row) == pytest.approx(float(direct), rel=1e-12, abs=1e-17)  # float64 K0


def test_lattice_alpha_two_methods_and_paper():
    alpha = en.lattice_alpha()
    high = en.lattice_alpha_mp(30)
    assert abs(alpha - float(high)) < 1e-14                         # same series, float64 vs 30 digits
    # second method: brute-force disc sum + continuum tail; the edge error decays ~ r_c^-2 (1.4e-6 at r_c = 400)
    coarse, fine = en.lattice_alpha("disc", 200.0), en.lattice_alpha("disc", 400.0)
    assert abs(fine - alpha) < 3e-6
    assert abs(fine - alpha) < abs(coarse - alpha)
    assert alpha == pytest.approx(en.PAPER_ALPHA, abs=5e-4)        # paper quotes 0.295 (3 digits)


def test_lattice_patch_is_translation_invariant_and_tends_to_sheet():
    x, u = lattice_patch(6, 6)
    xr, ur = _random_rigid_motion(x, u, seed=7)
    assert dipole_energy(xr, ur) == pytest.approx(dipole_energy(x, u), rel=1e-13)  # rounding only
    x, u = lattice_patch(41, 41)
    centre = np.argmin(np.linalg.norm(x - x.mean(axis=0), axis=1))
    # the central sphere of a 41 x 41 rhombus misses the sheet beyond the inscribed circle, r_in = 40 sin 60deg;
    # the continuum estimate of that far field is pi k / (2 A r_in), A = 2 sqrt 3 the cell area
    far_field = math.pi * K / (2 * 2 * math.sqrt(3.0) * 40 * math.sin(math.pi / 3))
    assert abs(dipole_energy(x, u, per_sphere=True)[centre] - en.lattice_energy_per_sphere()) < far_field


# -------------------------------------------------------------------------------------------------- helix
def test_boerdijk_coxeter_helix_for_two_per_turn():
    # N = 2 is the Boerdijk-Coxeter helix, in closed form: theta = arccos(-2/3), R = 3 sqrt3 / 10 * edge,
    # h = edge / sqrt 10
    helix = contact_helix(2)
    assert helix.twist == pytest.approx(math.acos(-2.0 / 3.0), rel=1e-14)
    assert helix.radius == pytest.approx(0.6 * math.sqrt(3.0), rel=1e-14)
    assert helix.rise == pytest.approx(2.0 / math.sqrt(10.0), rel=1e-14)


@pytest.mark.parametrize("n", [3, 7, 12, 40])
def test_contact_helix_touches_and_does_not_overlap(n):
    helix = contact_helix(n)
    assert np.allclose(helix.chord([1, n, n + 1]), 2.0, rtol=0, atol=1e-13)   # roundoff of the chord formula
    others = np.setdiff1d(np.arange(1, 5 * n), [1, n, n + 1])
    assert helix.chord(others).min() > 2.0 + 1e-6                            # genuinely apart, not grazing
    # large-N geometry against its analytic limit: the rolled triangular sheet, circumference 2 sqrt(N^2 + N + 1)
    # (+ O(1/N) curvature)
    assert 2 * math.pi * helix.radius == pytest.approx(2 * math.sqrt(n * n + n + 1), rel=2.0 / n**2)


def test_contact_helix_against_mpmath_root():
    n = 7
    with mpmath.workdps(30):
        def equations(r, t, h):
            return [4 * r**2 * mpmath.sin(m * t / 2) ** 2 + (m * h) ** 2 - 4 for m in (1, n, n + 1)]
        helix = contact_helix(n)
        root = mpmath.findroot(equations, (helix.radius, helix.twist, helix.rise))
    assert [helix.radius, helix.twist, helix.rise] == pytest.approx([float(v) for v in root], rel=1e-14)


def test_finite_helix_screw_sum_matches_all_pairs():
    for n, p in ((2, 30), (7, 150)):
        assert en.finite_helix_energy(n, p) == pytest.approx(en.finite_helix_energy_bruteforce(n, p), rel=1e-12)
    x, u = finite_helix(5, 40)
    xr, ur = _random_rigid_motion(x, u, seed=11)
    assert dipole_energy(xr, ur) == pytest.approx(dipole_energy(x, u), rel=1e-13)  # rigid motion: rounding only


def test_finite_helix_matches_mpmath_pair_sum():
    helix = contact_helix(4)
    x, u = helix_positions(helix, 25), helix_directions(helix, 25)
    exact = _mp_pair_sum(x.tolist(), u.tolist(), dps=30)   # same float geometry, 30-digit arithmetic
    assert en.finite_helix_energy(4, 25) == pytest.approx(float(exact), rel=1e-13)


@pytest.mark.parametrize("n", [3, 7, 25])
def test_infinite_helix_tail_makes_the_sum_independent_of_cutoff(n):
    base = en.infinite_helix_energy(n)
    longer = en.infinite_helix_energy(n, terms=4 * base.terms)
    assert abs(base.tail) > 1e-10                                  # the tail is not negligible ...
    assert abs(base.value - longer.value) < 1e-12 + 10 * base.tail_error  # ... and it is right
    # brute force for the direct part: the central sphere of 2001 sees sum_{m <= 1000} U(m) by screw symmetry
    positions, directions = finite_helix(n, 2001)
    centre = dipole_energy(positions, directions, per_sphere=True)[1000]
    pair = en.helix_pair_energy(contact_helix(n), np.arange(1, 1001))
    assert centre == pytest.approx(math.fsum(pair), rel=1e-12)   # float64 rounding of 2000 terms


def test_infinite_helix_tends_to_the_sheet():
    sheet = en.lattice_energy_per_sphere()
    gap_100 = (en.infinite_helix_energy(100).value - sheet) * 100**2
    gap_200 = (en.infinite_helix_energy(200).value - sheet) * 200**2
    # bending energy per sphere ~ B / N^2 with B of order the ring's 2.36; N^2 (u - u_sheet) must settle
    assert 0 < gap_100 < 2.36 and 0 < gap_200 < 2.36
    assert abs(gap_200 - gap_100) < 0.02 * gap_200


def test_relaxed_pitch_is_the_quadratic_form_minimum():
    n = 6
    psi, u_min = en.relaxed_helix_pitch(n)
    trial = np.linspace(-0.5 * math.pi, 0.5 * math.pi, 13)
    energies = [en.infinite_helix_energy(n, t).value for t in trial]
    assert u_min <= min(energies) + 1e-14
    assert en.infinite_helix_energy(n, psi).value == pytest.approx(u_min, abs=1e-13)
    assert u_min < en.infinite_helix_energy(n).value               # tangent dipoles are not the optimum


def test_paper_terminal_velocity_formula_is_its_energy_balance():
    # eq. (4.5) is 3/(4 pi) (u_chain - u_cyl(4.4)); N_c = 6.17 for alpha = 0.295
    for n in (5, 9, 30):
        gain = en.INFINITE_CHAIN_ENERGY_PER_SPHERE - en.paper_helix_energy_per_sphere(n)
        assert en.terminal_velocity_squared(gain) == pytest.approx(en.paper_terminal_velocity_squared(n), rel=1e-12)
    assert en.paper_critical_turn() == pytest.approx(6.17, abs=5e-3)


# ----------------------------------------------------------------------------------------------- OpenMM
@pytest.mark.parametrize("system", ["chain", "ring", "helix", "helix2", "lattice"])
def test_exact_sums_match_openmm_engine(system):
    if system == "chain":
        (x, u), exact = straight_chain(12), en.chain_energy(12)
    elif system == "ring":
        (x, u), exact = ring_of_spheres(15), en.ring_energy(15)
    elif system == "helix":
        (x, u), exact = finite_helix(7, 60), en.finite_helix_energy(7, 60)
    elif system == "helix2":
        (x, u), exact = finite_helix(2, 30), en.finite_helix_energy(2, 30)
    else:
        (x, u), exact = lattice_patch(5, 6), dipole_energy(*lattice_patch(5, 6))
    assert dipole_energy_openmm(x, u, platform="Reference") == pytest.approx(exact, rel=1e-10, abs=1e-10)


# --------------------------------------------------------------------------------------------------- CLI
def test_energy_command_json(capsys):
    assert cli_main(["energy", "ring", "--n", "6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("n", "energy_per_sphere", "energy_total", "delta_u_infinite_chain", "delta_u_finite_chain",
                "ftilde"):
        assert key in out
    assert out["energy_total"] == pytest.approx(en.ring_energy(6), rel=1e-15)
    assert cli_main(["energy", "lattice", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["alpha"] == pytest.approx(en.lattice_alpha(), rel=1e-15) and out["energy_total"] is None
    assert cli_main(["energy", "helix", "--n", "7", "--p", "50", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["energy_total"] == pytest.approx(en.finite_helix_energy(7, 50), rel=1e-15)


def test_energy_command_rejects_bad_input(capsys):
    assert cli_main(["energy", "ring", "--n", "1"]) == 2
    assert cli_main(["energy", "helix", "--n", "1"]) == 2
    assert cli_main(["energy", "chain", "--n", "4", "--p", "3"]) == 2
    assert "--n" in capsys.readouterr().err


def test_stiffness_command_writes_table_and_figures(tmp_path, capsys):
    assert cli_main(["stiffness", "--n-max", "30", "--out", str(tmp_path)]) == 0
    for name in ("stiffness.csv", "fig4_delta_u.png", "fig4_ftilde.png"):
        assert (tmp_path / name).stat().st_size > 0
    lines = (tmp_path / "stiffness.csv").read_text().splitlines()
    assert len(lines) == 1 + 28                                   # header + N = 3 .. 30
    assert cli_main(["stiffness", "--n-max", "5"]) == 2
