"""The granular terms of the cylinder scene (omm_magnets.granular) in the native integrator's kernel.

Each term's ``native_dissipation`` hands the kernel the constants of its Rayleigh function; the kernel computes the
same forces ``-dR/dv``, ``-dR/domega`` from the same state (mid-step positions, velocities after the first half
kick) and applies them in the same kick as the ``CustomIntegrator``'s dissipation group. So the two integrators
run the same trajectory up to the round-off of evaluating the same formulas in a different operation order (Lepton
differentiates the Rayleigh expression symbolically, the kernel evaluates the closed-form gradient).

Tolerance: :data:`ROUND_OFF` = 1e-10, relative to the largest displacement, velocity and angular velocity, after
500 steps (the same bound as tests/test_engine_integrators.py). The measured differences: 0 to 1e-14 for the table
terms and band damping, ~2e-12 for sphere-sphere friction (its stick/slide switch and the contact network make the
round-off grow fastest); 1e-10 leaves two orders of margin for other machines and compilers, and is still 8 to 10
orders below the effect of each term on the same 500 steps (checked, so the equality is not that of two runs
without the term).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import openmm
import pytest

from omm_magnets import granular
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.native.integrator import (Dissipation, PairDamping, PairFriction, RollingResistance, TableDamping,
                                           TableFriction, native_rigid_dipole_integrator)
from omm_magnets.systems.cylinder import CylinderScene

pytestmark = pytest.mark.usefixtures("native_plugin")      # skip without a toolchain, fail if the build fails

#: Relative round-off allowed after STEPS steps (module docstring): measured 0 .. 2e-12.
ROUND_OFF = 1e-10
STEPS = 500
#: Each term must change the motion of the same run by at least this much (relative), or the test proves nothing.
EFFECT = 1e-3


def small_cylinder():
    """A short cylinder (N = 3, 7 seed and 6 chain spheres, one clamped) thrown with random velocities and spins
    of ~0.3 of the velocity unit: contacts slide, bounce and stick within the 500 steps."""
    scene = CylinderScene(3, seed=7, straight=6)
    start = scene.assembly()
    rng = np.random.default_rng(1)
    n = start.n_spheres
    v = 0.3 * scene.velocity_unit * rng.normal(size=(n, 3)) * [1.0, 1.0, 0.3]
    w = 0.3 * scene.velocity_unit / scene.radius * rng.normal(size=(n, 3))
    v[list(start.clamped)] = 0.0
    w[list(start.clamped)] = 0.0
    return scene, dataclasses.replace(start, velocities=v, angular_velocities=w)


def run(assembly, terms, integrator, dt, steps=STEPS, platform="Reference"):
    msys = build_system(assembly, terms, EngineOptions(platform, integrator=integrator))
    assert msys.native_integrator == (integrator == "native")
    simulation = create_simulation(msys, dt=dt)
    simulation.step(steps)
    return msys.read_state(simulation.context)


def differences(a, b, start):
    """Largest differences of positions, velocities and angular velocities, relative to the motion's scale."""
    scale = np.abs(b.positions - start.positions).max()
    assert scale > 0, "nothing moved"
    return (np.abs(a.positions - b.positions).max() / scale,
            np.abs(a.velocities - b.velocities).max() / np.abs(b.velocities).max(),
            np.abs(a.angular_velocities - b.angular_velocities).max() / np.abs(b.angular_velocities).max())


def granular_terms(scene):
    """The default cylinder scene's dissipative terms (friction, damping; the 'full' model) and rolling
    resistance, with the scene's stiffnesses, offset, band and relaxation."""
    dissipative = [t for t in scene.terms() if t.kind == "dissipative"]
    rolling = granular.RollingResistance(0.05, scene.table_stiffness, scene.relaxation)
    return dissipative + [rolling]


def test_the_default_cylinder_scene_uses_the_terms_tested_here():
    kinds = {type(t) for t in CylinderScene(12).terms() if t.kind == "dissipative"}
    assert kinds == {granular.PairFriction, granular.RelaxedTableFriction, granular.TableDamping,
                     granular.BandContactDamping}


@pytest.mark.parametrize("name", ["pair_friction", "table_friction", "contact_damping", "table_damping",
                                  "rolling_resistance"])
def test_each_granular_term_alone_moves_alike_on_both_integrators(name):
    scene, start = small_cylinder()
    dissipative = {t.name: t for t in granular_terms(scene)}
    base = [t for t in scene.terms() if t.kind != "dissipative"]
    terms = base + [dissipative[name]]
    dt = scene.suggested_dt()
    native, custom = run(start, terms, "native", dt), run(start, terms, "custom", dt)
    assert max(differences(native, custom, start)) < ROUND_OFF
    without = run(start, base, "native", dt)
    assert max(differences(without, custom, start)[1:]) > EFFECT     # the term acts on this run


def test_the_cylinder_term_set_moves_alike_on_both_integrators():
    scene, start = small_cylinder()
    terms = [t for t in scene.terms() if t.kind != "dissipative"] + granular_terms(scene)
    dt = scene.suggested_dt()
    native, custom = run(start, terms, "native", dt), run(start, terms, "custom", dt)
    assert max(differences(native, custom, start)) < ROUND_OFF
    np.testing.assert_array_equal(native.positions[list(start.clamped)], start.positions[list(start.clamped)])


def test_the_default_cylinder_scene_builds_and_runs_natively():
    """N = 12, 80 chain spheres, the full granular model, from its rest state (contacts sticking under gravity
    and the magnetic load): 'auto' now takes the native step, which equals the custom one."""
    scene = CylinderScene(12)
    start = scene.assembly()
    msys = build_system(start, scene.terms(), EngineOptions())
    assert msys.native_integrator and msys.parameters["integrator"] == "native"
    assert not msys.dissipative and msys.system.getNumParticles() == 2 * start.n_spheres   # no slot particles
    d = msys.native_dissipation
    assert d.pair_friction and d.table_friction and d.pair_damping and d.table_damping
    assert d.table_friction.relaxation == scene.relaxation and d.contact_damping is None
    dt = scene.suggested_dt()
    native, custom = run(start, scene.terms(), "native", dt), run(start, scene.terms(), "custom", dt)
    assert max(differences(native, custom, start)) < ROUND_OFF


def test_zero_coefficients_give_no_native_term():
    scene = CylinderScene(3, seed=7, straight=6, friction=0.0, restitution=1.0)
    msys = build_system(scene.assembly(), scene.terms() + [granular.RollingResistance(0.0)], EngineOptions())
    assert msys.native_integrator
    assert msys.native_dissipation == Dissipation()                  # nothing dissipative left for the kernel


def test_the_native_terms_survive_serialisation():
    dissipation = Dissipation(
        table_friction=TableFriction(0.3, 2.0, 1.5, 0.1, relaxation=4.0),
        pair_friction=PairFriction(0.3, 1.0, 1.5, 3.01, 0.1, 4.0, [(1, 0), (1, 2)]),
        pair_damping=PairDamping(0.02, 3.01, [(0, 2)]),
        table_damping=TableDamping(0.05, 1.5),
        rolling_resistance=RollingResistance(0.05, 2.0, 1.5, 0.09, 4.0))
    assert dissipation.pair_friction.pairs == ((0, 1), (1, 2))
    integrator = native_rigid_dipole_integrator(1e-3, 3, dissipation=dissipation)
    text = openmm.XmlSerializer.serialize(integrator)
    for attribute in ('pairFrictionInverseMass="40"', 'kappa="140"', 'tableDampingCoefficient=".05"',
                      'rollingKappa="44.44', '<Pair i="1" j="2"/>', '<Pair i="0" j="2"/>'):
        assert attribute in text, attribute
    again = openmm.XmlSerializer.deserialize(text)
    assert openmm.XmlSerializer.serialize(again) == text


def test_invalid_native_terms_are_refused():
    with pytest.raises(InputError):
        PairFriction(0.3, 1.0, 1.5, 3.0, 0.1, 0.5, [(0, 1)])          # relaxation < 1
    with pytest.raises(InputError):
        PairDamping(0.02, 3.0, [(1, 1)])                             # a sphere with itself
    with pytest.raises(InputError):
        TableDamping(-1.0, 1.5)
    with pytest.raises(InputError):
        native_rigid_dipole_integrator(1e-3, 2, dissipation=Dissipation(pair_damping=PairDamping(0.1, 3.0, [(0, 5)])))
