"""The assay's inversions against closed forms computed in the test: ``B`` from the ring's frequency with the
finite-amplitude series ``1 + c eps^2 + d eps^4`` written out, ``B^2 = mu0 rho g a / G`` for the column (scipy's
``mu_0``), the paper's column bounds in closed form, and the shift's interpolation rule (linear in ``1/N^2``)
evaluated by hand between and beyond the table's rows."""
from __future__ import annotations

import math

import pytest
from scipy.constants import mu_0

from omm_magnets.theory import assay
from omm_magnets.theory.buckling import critical_g

RADIUS, DENSITY = 3e-3, 7500.0


def test_ring_remanence_divides_by_the_amplitude_series_written_here():
    """``Omega(eps) = Omega_modes (1 + c eps^2 + d eps^4)``, so at fixed ``f`` the pinched ring's ``B`` is the
    small-amplitude ``B`` divided by that series (closed form, the table's row N = 12 read here)."""
    c, d = assay.AMPLITUDE_SHIFT[12]
    small = assay.ring_remanence(12, RADIUS, 25.0, density=DENSITY).remanence
    for eps in (0.05, 0.1, 0.2):
        pinched = assay.ring_remanence(12, RADIUS, 25.0, amplitude=eps, density=DENSITY)
        assert pinched.remanence == pytest.approx(small / (1 + c * eps**2 + d * eps**4), rel=1e-13)  # rounding
        assert pinched.amplitude_shift == pytest.approx(c * eps**2 + d * eps**4, rel=1e-13)


def test_ring_continuum_remanence_is_the_papers_closed_form():
    """The paper's continuum reading ``B = sqrt(mu0 rho) a omega N^2 / 8.944`` (``omega = 2 pi f``, Hoppe's
    ``Omega N^2`` for the paper's K_eff), evaluated here with scipy's ``mu_0``."""
    for n, f in ((8, 12.0), (20, 3.5)):
        result = assay.ring_remanence(n, RADIUS, f, density=DENSITY)
        closed_form = math.sqrt(mu_0 * DENSITY) * RADIUS * 2 * math.pi * f * n**2 / 8.944
        assert result.remanence_continuum == pytest.approx(closed_form, rel=1e-4)   # 8.944 quoted to 4 digits


def test_ring_remanence_error_adds_the_budget_in_quadrature():
    """Independent relative errors add in quadrature: ``sigma_B / B = sqrt(sum_i r_i^2)``, with the frequency's
    share exactly ``sigma_f / f`` (``B`` linear in ``f``, an analytic derivative)."""
    result = assay.ring_remanence(16, RADIUS, 9.0, frequency_error=0.09, amplitude=0.15, density=DENSITY)
    assert result.budget["frequency"] == pytest.approx(0.01, rel=1e-13)
    total = math.sqrt(sum(r**2 for r in result.budget.values()))
    assert result.remanence_error == pytest.approx(result.remanence * total, rel=1e-13)
    assert result.budget["amplitude_shift"] > 0 and result.budget["contact_elasticity"] > 0


def test_shift_error_at_a_tabulated_row_is_its_two_sources_in_quadrature():
    """At a row of the table there is no interpolation: ``sigma = hypot(0.025 |s|, 1.3e-5)`` (the contact's
    relative uncertainty and the fits' absolute residual), the formula written out here."""
    for n, eps in ((12, 0.1), (40, 0.2)):
        c, d = assay.AMPLITUDE_SHIFT[n]
        shift = c * eps**2 + d * eps**4
        assert assay.shift_error(n, eps) == pytest.approx(math.hypot(0.025 * abs(shift), 1.3e-5), rel=1e-13)


def test_shift_coefficients_between_rows_are_linear_in_one_over_n_squared_by_hand():
    """Between rows 20 and 24 the shift's coefficients are the straight line in ``x = 1/N^2``, evaluated by hand
    at N = 22 (exact formula of linear interpolation)."""
    (c20, d20), (c24, d24) = assay.AMPLITUDE_SHIFT[20], assay.AMPLITUDE_SHIFT[24]
    weight = (1 / 22**2 - 1 / 20**2) / (1 / 24**2 - 1 / 20**2)
    c, d = assay.shift_coefficients(22)
    assert c == pytest.approx(c20 + weight * (c24 - c20), rel=1e-13)
    assert d == pytest.approx(d20 + weight * (d24 - d20), rel=1e-13)


def test_shift_coefficients_beyond_the_table_extrapolate_the_last_two_rows_to_one_over_n_squared_zero():
    """Beyond N = 80 the line through rows 60 and 80 in ``x = 1/N^2`` is continued; at ``N -> infinity``
    (``x = 0``) it is ``y80 - x80 (y60 - y80) / (x60 - x80)`` (closed form), reached as ``1/N^2`` at large N."""
    (c60, d60), (c80, d80) = assay.AMPLITUDE_SHIFT[60], assay.AMPLITUDE_SHIFT[80]
    x60, x80 = 1 / 60**2, 1 / 80**2
    limit_c = c80 - x80 * (c60 - c80) / (x60 - x80)
    limit_d = d80 - x80 * (d60 - d80) / (x60 - x80)
    slope_c = (c60 - c80) / (x60 - x80)
    for n in (100, 400):
        c, d = assay.shift_coefficients(n)
        assert c == pytest.approx(limit_c + slope_c * n**-2.0, rel=1e-12)
        assert d == pytest.approx(limit_d + (d60 - d80) / (x60 - x80) * n**-2.0, rel=1e-12)


def test_column_bounds_scale_as_the_root_of_radius_density_and_gravity():
    """``G = mu0 rho g a / B^2`` is the only way ``a``, ``rho`` and ``g`` enter (dimensional analysis: ``G_c(N)``
    is a pure number), so quadrupling any one of them doubles both bounds exactly and ``B_low^2 / (a rho g)`` is
    the same number for all (the inversion itself is checked in tests/test_assay.py)."""
    def bounds(radius=RADIUS, density=DENSITY, gravity=9.81):
        result = assay.column_remanence(radius, stands=6, buckles=9, density=density, gravity=gravity,
                                        base_stiffnesses=())
        return result.low, result.high
    low, high = bounds()
    for scaled in (bounds(radius=4 * RADIUS), bounds(density=4 * DENSITY), bounds(gravity=4 * 9.81)):
        assert scaled[0] == pytest.approx(2 * low, rel=1e-13)              # exact scaling: rounding only
        assert scaled[1] == pytest.approx(2 * high, rel=1e-13)
    assert low**2 / (RADIUS * DENSITY * 9.81) == pytest.approx(mu_0 / critical_g(6).g_c, rel=1e-9)  # CODATA mu0


def test_column_paper_bounds_are_the_closed_form_n_to_the_three_halves():
    """The paper's ``G_c = (0.4817 / N)^3`` gives ``B = sqrt(mu0 rho g a) (N / 0.4817)^{3/2}`` in closed form."""
    result = assay.column_remanence(RADIUS, stands=7, buckles=11, density=DENSITY, gravity=9.81, base_stiffnesses=())
    weight = math.sqrt(mu_0 * DENSITY * 9.81 * RADIUS)
    assert result.paper_low == pytest.approx(weight * (7 / 0.4817) ** 1.5, rel=1e-13)
    assert result.paper_high == pytest.approx(weight * (11 / 0.4817) ** 1.5, rel=1e-13)
    assert result.central == pytest.approx(0.5 * (result.low + result.high), rel=1e-15)


def test_contact_elasticity_budget_is_hertz_compression_times_five_quarters():
    """Hertz contacts compress the ring by ``delta0 = (F / k)^{2/3}`` (``F = -3 U / 2N``, the virial of the exact
    ring energy ``U``, eq. 2.13; ``k`` NdFeB's Hertz constant at the assay's ``B``), and a ring scaled by
    ``s / 2 = 1 - delta0 / 2`` at fixed masses has ``Omega ~ s^{-5/2}`` (``K ~ s^-2``, ``rho_l ~ 1/s``,
    ``L ~ s``): the budget's contact term is ``(5/2)(delta0 / 2)``. Only the spheres' moment of inertia does not
    scale; its share falls as ``1/N^2`` (measured 2.2 % at N = 12, 0.85 % at N = 20)."""
    from omm_magnets.theory.energetics import ring_energy
    from omm_magnets.theory.ring_modes import ndfeb_contact_stiffness_natural
    for n, tolerance in ((12, 0.03), (20, 0.012)):
        result = assay.ring_remanence(n, RADIUS, 25.0 * 144 / n**2, density=DENSITY)
        force = -3 * ring_energy(n) / (2 * n)
        delta0 = (force / ndfeb_contact_stiffness_natural(RADIUS, result.remanence)) ** (2 / 3)
        assert result.budget["contact_elasticity"] == pytest.approx(1.25 * delta0, rel=tolerance)
