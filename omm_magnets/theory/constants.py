r"""The paper's constants, each defined once (Vella, du Pontavice, Hall & Goriely, *The magneto-elastica*).

Energies in ``E0 = B^2 a^3 / mu0``, lengths in ``a``, stiffness in ``B^2 a^4 / mu0``, time in
``a sqrt(mu0 rho) / B``. ``tests/test_architecture.py`` checks that no other module assigns these names.
"""
from __future__ import annotations

import math

#: Apery's constant ``zeta(3)`` (the double nearest; mpmath agrees to the last bit).
ZETA3 = 1.2020569031595942
#: Effective bending stiffness ``K_eff / (B^2 a^4 / mu0) = (pi/18)(zeta(3) + 1/6)`` (eq. 2.13); it is also the
#: N -> infinity limit of the dimensionless stiffness ``ftilde(N)`` of eq. 2.16.
K_EFF_NATURAL = math.pi / 18.0 * (ZETA3 + 1.0 / 6.0)
#: Per-sphere energy of the infinite straight chain, ``-pi zeta(3) / 9`` (E0), eq. 2.8.
INFINITE_CHAIN_ENERGY_PER_SPHERE = -math.pi * ZETA3 / 9.0
#: Contact load of an infinite straight head-to-tail chain of touching spheres, ``B^2 a^2 / mu0``: the pair force at
#: ``2 a k`` is ``(pi/6) k^{-4}`` and ``k`` pairs straddle each bond, so ``(pi/6) zeta(3)`` (0.629; also ``E0/a`` of
#: ``sum_d d * 6 K/(2d)^4`` with ``K = 4 pi/9``). The largest load touching spheres carry in a line; a ring of N
#: carries less (0.605 at N = 12, 0.627 at 40).
CHAIN_CONTACT_LOAD = math.pi / 6.0 * ZETA3
#: The ring's ``Omega N^2 = pi^2 sqrt((3/5)(zeta(3) + 1/6))`` for the n = 2 mode (eq. 4.3).
OMEGA_N2_CONTINUUM = math.pi**2 * math.sqrt(0.6 * (ZETA3 + 1.0 / 6.0))
#: The heavy column's prefactor as printed, ``N_c ~ 0.4817 G^(-1/3)`` (section 3).
PAPER_PREFACTOR = 0.4817
#: Greenhill's heavy-column constant: a clamped-free rod buckles at ``rho_l g L^3 / K = 7.8373`` (Wang 1986).
GREENHILL_CONSTANT = 7.837347
#: The sheet energy coefficient alpha as the paper gives it (section 4b), for comparison only.
PAPER_ALPHA = 0.295
#: The paper's rolling threshold of the self-assembling cylinder (its theory, section 4b) and its experiments'.
PAPER_CYLINDER_THRESHOLD_N = 7
EXPERIMENT_CYLINDER_THRESHOLD_N = (9, 1)
