"""More situations of the DEM contact stepped side by side with LAMMPS (``pair granular``, ``fix wall/gran``; the
PyPI wheel, a second code written independently), compared after every step as in tests/test_lammps_granular.py
(whose helpers, data file and commands this file reuses; its docstring gives the reason for the tolerance: the
two codes sum the same terms in other orders, so they differ by round-off, 1e-9 of each quantity's scale over the
run is far above that and far below any change of the law):

* a side wall (LAMMPS's ``xplane``, the package's ``Walls`` with the granular law) with the table and a pair
  contact at once: a sphere rolling along the table knocks a second one against the wall; two side walls and the
  table at once (a corner); spheres of two sizes against the wall and the table;
* three spheres meeting at once: one thrown, spinning, at a touching pair, no table: two contacts of one sphere
  open and close within the same steps;
* a sphere spinning about the table's normal while it slides and rolls: neither code has a twisting or rolling
  resistance, so the spin about z is untouched (the torque of a tangential force at the contact point directly
  below the centre has no z component) while the other components change.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from omm_magnets import granular
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.terms import Gravity, HertzContact, Table, Walls
from test_lammps_granular import A, E, MASS, NU, RHO, ROUND_OFF, lammps_commands

G = 9.81
#: The overlap at which the table carries a sphere's weight, (m g / k_table)^{2/3}.
REST = (MASS * G / granular.table_hertz_constant(A, E, NU)) ** (2 / 3)


def material(e, mu):
    return (f"hertz/material {E!r} {float(e)!r} {NU!r} damping coeff_restitution tangential mindlin NULL 1.0 "
            f"{float(mu)!r}")


def polydisperse(data, commands, radii, densities):
    """The data file and commands of lammps_commands with each sphere's own diameter, density and mass."""
    lines = data.split("\n")
    first = lines.index("Atoms # sphere") + 2
    for i, (a, rho) in enumerate(zip(radii, densities)):
        fields = lines[first + i].split()
        fields[2], fields[3] = repr(2 * a), repr(float(rho))
        lines[first + i] = " ".join(fields)
    masses = [4 / 3 * math.pi * a**3 * rho for a, rho in zip(radii, densities)]
    at = commands.index(next(c for c in commands if c.startswith("set atom * mass")))
    commands = commands[:at] + [f"set atom {i + 1} mass {m!r}" for i, m in enumerate(masses)] + commands[at + 1:]
    gravity = next((c for c in commands if c.startswith("fix gravity")), None)
    if gravity:              # the weight of each sphere (addforce takes one value for the group: a variable per atom)
        g = -float(gravity.split()[-1]) / MASS
        commands[commands.index(gravity)] = f"fix gravity free addforce 0.0 0.0 v_weight"
        commands.insert(commands.index("fix gravity free addforce 0.0 0.0 v_weight"),
                        f"variable weight atom -mass*{g!r}")
    return "\n".join(lines), commands


def lammps_states(lammps_class, workdir, positions, velocities, spins, steps, *, e, mu, dt, table, gravity,
                  side_walls=(), radii=None, densities=None):
    """LAMMPS's positions, velocities and angular velocities after every step, ``(steps + 1, 3, n, 3)``; each of
    ``side_walls`` (``"x"`` or ``"y"``) a ``fix wall/gran ... xplane 0.0 NULL`` (``yplane``) of the same law;
    ``radii`` and ``densities`` (m, kg/m^3) give each sphere its own."""
    data, commands = lammps_commands(positions, velocities, spins, e=e, mu=mu, dt=dt, table=table, gravity=gravity)
    if radii is not None:
        data, commands = polydisperse(data, commands, radii, densities)
    for axis in side_walls:
        commands.insert(commands.index(next(c for c in commands if c.startswith("timestep"))),
                        f"fix side{axis} free wall/gran granular {material(e, mu)} {axis}plane 0.0 NULL")
    path = workdir / "spheres.data"
    path.write_text(data)
    lmp = lammps_class(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    for line in commands:
        lmp.command(line.format(data=path))

    def atoms(name):
        values = np.array(lmp.numpy.extract_atom(name))
        return values[np.argsort(np.array(lmp.numpy.extract_atom("id")))][:, :3].copy()
    states = []
    for step in range(steps + 1):
        if step:
            lmp.command("run 1 pre no post no")
        states.append((atoms("x"), atoms("v"), atoms("omega")))
    lmp.close()
    return np.array(states)


def package_states(positions, velocities, spins, steps, *, e, mu, dt, table, gravity, side_walls=(),
                   radii=None, densities=None):
    """The same in omm-magnets (Hertz terms + GranularContact, native step, Reference platform), and its energies
    at the end."""
    n = len(positions)
    assembly = SphereAssembly(np.asarray(positions, float), np.tile([0.0, 0.0, 1.0], (n, 1)), A, 1.195, RHO,
                              velocities=np.asarray(velocities, float), angular_velocities=np.asarray(spins, float),
                              allowed_overlap=0.01 * A, radii=radii, densities=densities)
    terms = [HertzContact(granular.pair_hertz_constant(A, E, NU))]
    if table:
        terms.append(Table(granular.table_hertz_constant(A, E, NU)))
    planes = tuple((0.0, 0.0, 0.0, float(axis == "x"), float(axis == "y"), 0.0) for axis in side_walls)
    walls = tuple((*plane, mu) for plane in planes)
    if planes:
        terms.append(Walls(planes=planes, stiffness=granular.table_hertz_constant(A, E, NU)))
    if gravity:
        terms.append(Gravity(gravity))
    terms.append(granular.GranularContact(E, e, mu, poisson_ratio=NU, table=table, walls=walls))
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator="native"))
    simulation = create_simulation(msys, dt=dt)
    states = []
    for step in range(steps + 1):
        if step:
            simulation.step(1)
        s = msys.read_state(simulation.context)
        states.append((s.positions, s.velocities, s.angular_velocities))
    return np.array(states), msys.energies(simulation.context)


def assert_same(lmp, omm):
    """Every step's positions (displacements), velocities and angular velocities to ROUND_OFF of their scale."""
    displacement = lmp[:, 0] - lmp[0, 0]
    for k, name, scale in ((0, "positions", np.abs(displacement).max()), (1, "velocities", np.abs(lmp[:, 1]).max()),
                           (2, "angular velocities", np.abs(lmp[:, 2]).max())):
        difference = np.abs(omm[:, k] - lmp[:, k]).max()
        assert difference <= ROUND_OFF * scale, f"{name}: the codes differ by {difference / scale:.2e} of {scale:.3g}"


@pytest.fixture(scope="module")
def lammps_class(lammps_library):
    return lammps_library


def test_a_sphere_rolling_on_the_table_knocks_another_against_a_side_wall(lammps_class, tmp_path):
    """On the table under gravity (e = 0.6, mu = 0.4 everywhere): sphere 1 rolls (with some slip and sideways
    spin) into sphere 0, which rests 1 um from the wall x = 0 and is driven into it: the wall, the table and the
    pair contact act at once on sphere 0, the three histories kept apart. Step by step as LAMMPS's
    ``fix wall/gran ... xplane``."""
    positions = [[A + 1e-6, 0.0, A - REST], [3 * A + 2e-5, 0.2 * A, A - REST]]
    velocities = [[0.0, 0.0, 0.0], [-0.1, 0.01, 0.0]]
    spins = [[0.0, 0.0, 0.0], [5.0, -30.0, 8.0]]
    law = dict(e=0.6, mu=0.4, dt=2e-6, table=True, gravity=G, side_walls=("x",))
    lmp = lammps_states(lammps_class, tmp_path, positions, velocities, spins, 900, **law)
    omm, energies = package_states(positions, velocities, spins, 900, **law)
    assert_same(lmp, omm)
    assert lmp[:, 0, 0, 0].min() < A                             # sphere 0 pressed into the wall
    assert np.any(np.linalg.norm(lmp[:, 0, 1] - lmp[:, 0, 0], axis=1) < 2 * A)     # the pair touched


def test_a_spinning_sphere_thrown_at_a_touching_pair_meets_both_at_once(lammps_class, tmp_path):
    """No table or gravity, e = 0.7, mu = 0.3: a touching pair at rest, a third sphere thrown at its middle, a
    little off the plane and spinning, touches both within the same steps; the pair's own contact is loaded by the
    impact and opens again. Step by step as LAMMPS's pair granular."""
    positions = [[-A, 0.0, 0.0], [A, 0.0, 0.0], [0.0, math.sqrt(3) * A + 2e-5, 0.05 * A]]
    velocities = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.002, -0.15, 0.0]]
    spins = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [40.0, 10.0, -25.0]]
    law = dict(e=0.7, mu=0.3, dt=1e-6, table=False, gravity=0.0)
    lmp = lammps_states(lammps_class, tmp_path, positions, velocities, spins, 700, **law)
    omm, _ = package_states(positions, velocities, spins, 700, **law)
    assert_same(lmp, omm)
    x = lmp[:, 0]
    d02, d12 = (np.linalg.norm(x[:, k] - x[:, 2], axis=1) < 2 * A for k in (0, 1))
    assert np.any(d02 & d12)                                    # both contacts of sphere 2 at once
    assert np.abs(lmp[-1, 1, 0]).max() > 0.01                   # the pair was set moving


def test_a_sphere_spinning_about_the_vertical_keeps_that_spin_while_it_slides_to_rolling(lammps_class, tmp_path):
    """A sphere on the table (gravity, e = 0.5, mu = 0.3) sliding at 0.01 m/s with spin (6, -5, 50) rad/s:
    the friction changes the horizontal spin and the velocity (they end rolling) but exerts no torque about z, so
    omega_z stays 50 rad/s to round-off in both codes (no twisting resistance in either law), which agree step
    by step; 4 ms after the slip stopped (t* = 2 |u0| / (7 mu g) = 3 ms) the spring's stick oscillation has decayed
    (e^-17) and the slip is 1e-6 of the start's speed."""
    positions = [[0.0, 0.0, A - REST]]
    velocities = [[0.01, 0.0, 0.0]]
    spins = [[6.0, -5.0, 50.0]]
    law = dict(e=0.5, mu=0.3, dt=4e-6, table=True, gravity=G)
    lmp = lammps_states(lammps_class, tmp_path, positions, velocities, spins, 1800, **law)
    omm, _ = package_states(positions, velocities, spins, 1800, **law)
    assert_same(lmp, omm)
    assert np.abs(omm[:, 2, 0, 2] - 50.0).max() < 1e-12 * 50.0
    # it ends rolling: the slip v - a omega x z vanishes
    v, w = omm[-1, 1, 0], omm[-1, 2, 0]
    slip = v[:2] - A * np.array([w[1], -w[0]])
    assert np.abs(slip).max() < 1e-6 * 0.01


def test_spheres_of_two_sizes_on_the_table_and_a_side_wall_step_as_lammps(lammps_class, tmp_path):
    """A 1.5 mm steel-dense sphere rolling on the table into the side wall, rebounding into a 3 mm one resting
    on the table (gravity, e = 0.7, mu = 0.35): each sphere's own radius in the wall's and table's ``R* = a_i``,
    mass ``m* = m_i`` and torque arm ``a_i``, and the unequal pair's ``R*`` and ``m*``, step by step as LAMMPS
    (each sphere's diameter, density and mass in its data file, the weight per atom)."""
    a_small, rho_small = 1.5e-3, 7850.0
    m_small = 4 / 3 * math.pi * a_small**3 * rho_small
    rest_small = (m_small * G / (4 / 3 * granular.effective_modulus(E, NU) * math.sqrt(a_small))) ** (2 / 3)
    positions = [[a_small + 3e-5, 0.0, a_small - rest_small], [a_small + 3e-5 + 4.2e-3, 0.3 * A, A - REST]]
    velocities = [[-0.12, 0.02, 0.0], [0.0, 0.0, 0.0]]
    spins = [[10.0, 60.0, -5.0], [0.0, 0.0, 0.0]]
    law = dict(e=0.7, mu=0.35, dt=2e-6, table=True, gravity=G, side_walls=("x",), radii=[a_small, A],
               densities=[rho_small, RHO])
    lmp = lammps_states(lammps_class, tmp_path, positions, velocities, spins, 1250, **law)
    omm, _ = package_states(positions, velocities, spins, 1250, **law)
    assert_same(lmp, omm)
    x = lmp[:, 0]
    assert x[:, 0, 0].min() < a_small                                           # the small one hit the wall
    assert np.any(np.linalg.norm(x[:, 1] - x[:, 0], axis=1) < A + a_small)     # and then the big one


def test_a_sphere_thrown_into_a_corner_bounces_off_both_walls_and_the_table(lammps_class, tmp_path):
    """Two side walls (x = 0 and y = 0) and the table, gravity, e = 0.5, mu = 0.5: a spinning sphere thrown
    down into the corner hits the table and both walls within a few contact times, sticking and sliding on each;
    three wall histories of one sphere kept apart, step by step as LAMMPS."""
    positions = [[A + 2.37e-5, A + 6.1e-5, A + 4.2e-5]]     # no contact starting exactly at a step (a tie)
    velocities = [[-0.1, -0.07, -0.12]]
    spins = [[30.0, -50.0, 80.0]]
    law = dict(e=0.5, mu=0.5, dt=2e-6, table=True, gravity=G, side_walls=("x", "y"))
    lmp = lammps_states(lammps_class, tmp_path, positions, velocities, spins, 1200, **law)
    omm, _ = package_states(positions, velocities, spins, 1200, **law)
    assert_same(lmp, omm)
    x = lmp[:, 0, 0]
    assert x[:, 0].min() < A and x[:, 1].min() < A and x[:, 2].min() < A          # all three were touched


def test_a_cluster_dropped_on_the_table_with_high_friction_steps_as_lammps(lammps_class, tmp_path):
    """Four touching spheres dropped together onto the table (gravity, e = 0.3, mu = 1.0: most contacts stick):
    five pair contacts and four table contacts loaded at once, sticking and slipping, step by step as LAMMPS."""
    h = A + 3e-5
    positions = [[0.0, 0.0, h], [2 * A - 1e-6, 0.0, h], [A, math.sqrt(3) * A - 1e-6, h],
                 [A, A / math.sqrt(3), h + 2 * A * math.sqrt(2 / 3) - 1e-6]]
    velocities = [[0.01, 0.0, -0.05], [0.0, 0.01, -0.05], [-0.01, 0.0, -0.05], [0.0, 0.0, -0.05]]
    spins = [[5.0, 0.0, 0.0], [0.0, -5.0, 0.0], [0.0, 0.0, 8.0], [3.0, 3.0, 0.0]]
    law = dict(e=0.3, mu=1.0, dt=2e-6, table=True, gravity=G)
    lmp = lammps_states(lammps_class, tmp_path, positions, velocities, spins, 800, **law)
    omm, _ = package_states(positions, velocities, spins, 800, **law)
    assert_same(lmp, omm)
    assert lmp[:, 0, :3, 2].min() < A                                 # the bottom three reached the table
