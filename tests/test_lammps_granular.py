"""The DEM contact (omm_magnets.granular on the native integrator) against LAMMPS's ``pair granular`` and
``fix wall/gran`` (the PyPI wheel, a second code written independently), on the same few spheres with the same
parameters, compared step by step: positions, velocities and angular velocities after every step.

Both codes run velocity Verlet (LAMMPS's ``fix nve/sphere``; the native step with the contact forces evaluated at
the end-of-step positions and half-step velocities, omm_magnets.granular), with the same law term by term, so the
two trajectories differ by round-off only: the two codes sum the same terms in other orders (and the package
converts to its internal mm/ms/g units and back), about 1e-16 of each quantity per step, grown by the contact's
sensitivity over a few hundred steps. A tolerance of 1e-9 of each quantity's scale over the run is far above that
(measured: the worst case below is 2e-12) and far below any change of the law: a sign, an exponent, the history
kept on opening or the Coulomb cap left out changes the trajectory at 1e-4 or more (benchmarks/mutants.py,
docs/testing.md).

The scenes (no dipoles: the contact law alone, gravity where stated):

* a sphere dropped onto a clamped one, off-centre and spinning: the contact closes, sticks and slides, opens, and
  closes again on the second bounce; the history is created, kept, deleted and created again;
* an oblique impact of two free spheres and an oblique impact on the table: the tangential force first sticks
  (``|F_t| < mu |F_n|``), then slides (``|F_t| = mu |F_n|``), and the spheres leave spinning;
* three spheres resting on the table under gravity, the outer two pushed along the table: they slide, then the
  static friction holds them in rolling (``v = a omega`` at the contact, ``|F_t| < mu |F_n|``), at the speed the
  angular momentum about the contact point fixes (``5/7`` of the sliding start).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from omm_magnets import granular
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.terms import Gravity, HertzContact, Table

A = 3e-3                      # radius, m
RHO = 7500.0                  # kg/m^3
E = 1e9                       # Young's modulus, Pa (the cylinder scene's softened NdFeB)
NU = 0.24
MASS = 4.0 / 3.0 * math.pi * A**3 * RHO
#: Round-off of two codes summing the same terms in other orders, grown over the run (module docstring).
ROUND_OFF = 1e-9


def lammps_commands(positions, velocities, spins, *, e, mu, dt, table, gravity, clamped=()):
    """The data file's text and the input commands of these spheres in LAMMPS (``units si``, atom_style sphere):
    ``pair granular`` and (``table``) ``fix wall/gran`` with ``hertz/material E e nu damping coeff_restitution
    tangential mindlin NULL 1.0 mu``; gravity as ``fix addforce`` ``-m g`` on the free spheres; the clamped spheres
    (type 2) left out of the integration, the wall and gravity, and frozen (``fix freeze``: pair granular then takes
    the other sphere's mass as the pair's reduced mass, as the package does for a clamped sphere)."""
    x = np.asarray(positions, float)
    low, high = x.min(axis=0) - 20 * A, x.max(axis=0) + 20 * A
    low[2] = min(low[2], -2 * A)
    low, high = low.tolist(), high.tolist()
    lines = ["omm-magnets test_lammps_granular", "", f"{len(x)} atoms", "2 atom types", "",
             f"{low[0]!r} {high[0]!r} xlo xhi", f"{low[1]!r} {high[1]!r} ylo yhi", f"{low[2]!r} {high[2]!r} zlo zhi",
             "", "Atoms # sphere", ""]
    for i, p in enumerate(x.tolist()):
        lines.append(f"{i + 1} {2 if i in clamped else 1} {2 * A!r} {RHO!r} {p[0]!r} {p[1]!r} {p[2]!r}")
    lines += ["", "Velocities", ""]
    for i, (v, w) in enumerate(zip(np.asarray(velocities, float).tolist(), np.asarray(spins, float).tolist())):
        lines.append(f"{i + 1} {v[0]!r} {v[1]!r} {v[2]!r} {w[0]!r} {w[1]!r} {w[2]!r}")
    material = (f"hertz/material {E!r} {float(e)!r} {NU!r} damping coeff_restitution tangential mindlin NULL 1.0 "
                f"{float(mu)!r}")
    commands = ["units si", "dimension 3", "boundary f f f", "atom_style sphere", "atom_modify map array sort 0 0.0",
                "newton off", "comm_modify vel yes", "read_data {data}", f"set atom * mass {MASS!r}",
                "group free type 1", "pair_style granular", f"pair_coeff * * {material}",
                f"neighbor {0.2 * A!r} nsq", "neigh_modify every 1 delay 0 check yes",
                "fix integrate free nve/sphere", "group clamped type 2", "fix hold clamped freeze"]
    if table:
        commands.append(f"fix table free wall/gran granular {material} zplane 0.0 NULL")
    if gravity:
        commands.append(f"fix gravity free addforce 0.0 0.0 {-MASS * gravity!r}")
    commands += [f"timestep {float(dt)!r}", "thermo 0", "run 0"]
    return "\n".join(lines) + "\n", commands


class Lammps:
    """The spheres in a serial LAMMPS instance, stepped one step at a time (``run 1 pre no post no``: the setup's
    force evaluation, which does not advance the history, happens once, in ``run 0``)."""

    def __init__(self, lammps_class, workdir, positions, velocities, spins, **law):
        data, commands = lammps_commands(positions, velocities, spins, **law)
        path = workdir / "spheres.data"
        path.write_text(data)
        self.lmp = lammps_class(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        for line in commands:
            self.lmp.command(line.format(data=path))

    def _atoms(self, name):
        values = np.array(self.lmp.numpy.extract_atom(name))
        return values[np.argsort(np.array(self.lmp.numpy.extract_atom("id")))][:, :3].copy()

    def step(self):
        self.lmp.command("run 1 pre no post no")

    def state(self):
        return self._atoms("x"), self._atoms("v"), self._atoms("omega")

    def forces(self):
        return self._atoms("f"), self._atoms("torque")


class Package:
    """The same spheres in omm-magnets: the conservative Hertz terms carry the elastic normal force, the
    GranularContact term the rest (omm_magnets.granular), on the native integrator, Reference platform."""

    def __init__(self, positions, velocities, spins, *, e, mu, dt, table, gravity, clamped=()):
        n = len(positions)
        assembly = SphereAssembly(np.asarray(positions, float), np.tile([0.0, 0.0, 1.0], (n, 1)), A, 1.195, RHO,
                                  velocities=np.asarray(velocities, float),
                                  angular_velocities=np.asarray(spins, float), clamped=tuple(clamped),
                                  allowed_overlap=0.01 * A)
        terms = [HertzContact(granular.pair_hertz_constant(A, E, NU))]
        if table:
            terms.append(Table(granular.table_hertz_constant(A, E, NU)))
        if gravity:
            terms.append(Gravity(gravity))
        terms.append(granular.GranularContact(E, e, mu, poisson_ratio=NU, table=table))
        self.msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator="native"))
        self.simulation = create_simulation(self.msys, dt=dt)

    def step(self):
        self.simulation.step(1)

    def state(self):
        s = self.msys.read_state(self.simulation.context)
        return s.positions, s.velocities, s.angular_velocities

    def spring_energy(self):
        """The tangential springs' stored energy ``(1/2) k_t |xi|^2`` summed over the contacts, J."""
        return self.msys.energies(self.simulation.context)["tangential_spring"]


def run_both(lammps_class, tmp_path, positions, velocities, spins, steps, **law):
    """Step both codes ``steps`` times; every step's states (``(steps + 1, n, 3)`` arrays x, v, w of each code),
    LAMMPS's forces and torques after each step, and the package's tangential spring energy."""
    lmp = Lammps(lammps_class, tmp_path, positions, velocities, spins, **law)
    omm = Package(positions, velocities, spins, **law)
    record = {key: [] for key in ("lammps", "omm", "force", "torque", "spring")}
    for step in range(steps + 1):
        if step:
            lmp.step()
            omm.step()
        record["lammps"].append(lmp.state())
        record["omm"].append(omm.state())
        force, torque = lmp.forces()
        record["force"].append(force)
        record["torque"].append(torque)
        record["spring"].append(omm.spring_energy())
    lmp.lmp.close()
    return {"lammps": np.array(record["lammps"]), "omm": np.array(record["omm"]), "force": np.array(record["force"]),
            "torque": np.array(record["torque"]), "spring": np.array(record["spring"])}


def assert_same_trajectory(run, free):
    """Positions, velocities and angular velocities of every free sphere, every step, to ROUND_OFF of each
    quantity's largest value over the run (positions: of the displacement from the start)."""
    lmp, omm = run["lammps"][:, :, free], run["omm"][:, :, free]
    displacement = lmp[:, 0] - lmp[0, 0]
    scales = (np.abs(displacement).max(), np.abs(lmp[:, 1]).max(), np.abs(lmp[:, 2]).max())
    for quantity, name, scale in zip(range(3), ("positions", "velocities", "angular velocities"), scales):
        difference = np.abs(omm[:, quantity] - lmp[:, quantity]).max()
        assert difference <= ROUND_OFF * scale, f"{name}: the codes differ by {difference / scale:.2e} of {scale:.3g}"


def tangential_ratio(force, normal):
    """``|F_t| / |F_n|`` of a force on one sphere at a contact of normal ``normal`` (one per step)."""
    fn = np.einsum("ij,ij->i", force, normal)
    ft = np.linalg.norm(force - fn[:, None] * normal, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):         # no force out of contact
        return ft / np.abs(fn), fn


@pytest.fixture(scope="module")
def lammps_class(lammps_library):
    return lammps_library


def test_a_contact_that_closes_slides_opens_and_closes_again(lammps_class, tmp_path):
    """A sphere dropped from 10 um onto a clamped one, 0.15 a off its axis, spinning: the contact closes
    (history created at zero), sticks then slides (history kept and rescaled), opens on the rebound (history
    deleted) and closes again on the second bounce (created again, at zero): step by step as LAMMPS, whose
    pair granular deletes the history of a contact that opens (pair_granular.cpp: a pair no longer touching has its
    history zeroed). A history kept through the flight would start the second contact with the first one's spring
    (benchmarks/mutants.py: "history kept on opening")."""
    gap = 10e-6
    positions = [[0.0, 0.0, 0.0], [0.15 * A, 0.0, math.sqrt((2 * A + gap)**2 - (0.15 * A)**2)]]
    velocities = [[0.0, 0.0, 0.0], [0.004, 0.002, 0.0]]
    spins = [[0.0, 0.0, 0.0], [30.0, -20.0, 10.0]]
    run = run_both(lammps_class, tmp_path, positions, velocities, spins, 2400, e=0.7, mu=0.3, dt=2e-6, table=False,
                   gravity=9.81, clamped=(0,))
    assert_same_trajectory(run, [1])
    x = run["lammps"][:, 0]
    touching = np.linalg.norm(x[:, 1] - x[:, 0], axis=1) < 2 * A
    changes = np.flatnonzero(np.diff(touching.astype(int)))
    # closes, opens, closes again, opens again: two separate contacts of the same pair within the run
    assert len(changes) >= 3 and touching[changes[0] + 1] and not touching[changes[1] + 1], changes
    first, flight, second = (slice(changes[0] + 1, changes[1] + 1), slice(changes[1] + 1, changes[2] + 1),
                             slice(changes[2] + 1, None))
    spring = run["spring"]
    assert spring[first].max() > 0 and np.all(spring[flight] == 0.0)       # loaded, then deleted with the contact
    assert spring[second].max() > 0                                       # created again
    # it stuck and it slid: |F_t| < mu |F_n| at some steps of the first contact and = mu |F_n| at others
    normal = (x[:, 1] - x[:, 0]) / np.linalg.norm(x[:, 1] - x[:, 0], axis=1)[:, None]
    ratio, _ = tangential_ratio(run["force"][:, 1] - [0.0, 0.0, -MASS * 9.81], normal)
    in_first = ratio[first]
    assert np.any(in_first < 0.3 * (1 - 1e-3)) and np.any(np.abs(in_first - 0.3) < 1e-9)


@pytest.mark.parametrize("on", ["sphere", "table"])
def test_an_oblique_impact_sticks_then_slides_and_leaves_spinning(lammps_class, tmp_path, on):
    """An oblique impact at 0.2 m/s, 25 degrees from the normal, no spin, e = 0.5, mu = 0.3, no gravity: on a free
    sphere at rest, and on the table. Step by step as LAMMPS through the contact and after it. The tangential force
    first sticks (the Mindlin spring loads below the cap), then slides at the cap as the normal force falls; the
    sphere leaves spinning, its spin bounded by Coulomb: ``I |d omega| <= a mu |dP_n|`` (the lever is at most a),
    and short of it (it stuck for a while)."""
    speed, angle, mu = 0.2, math.radians(25), 0.3
    velocity = [speed * math.sin(angle), 0.0, -speed * math.cos(angle)]
    if on == "sphere":
        positions = [[0.0, 0.0, 0.0], [0.0, 0.0, 2 * A + 1e-6]]
        velocities, spins, table, mover = [[0.0, 0.0, 0.0], velocity], np.zeros((2, 3)), False, 1
    else:
        positions, velocities, spins, table, mover = [[0.0, 0.0, A + 1e-6]], [velocity], np.zeros((1, 3)), True, 0
    run = run_both(lammps_class, tmp_path, positions, velocities, spins, 700, e=0.5, mu=mu, dt=5e-7, table=table,
                   gravity=0.0)
    assert_same_trajectory(run, list(range(len(positions))))
    x, v, w = (run["lammps"][:, q, mover] for q in range(3))
    if on == "sphere":
        gap = x - run["lammps"][:, 0, 0]
        normal = gap / np.linalg.norm(gap, axis=1)[:, None]
        touching = np.linalg.norm(gap, axis=1) < 2 * A
    else:
        normal = np.tile([0.0, 0.0, 1.0], (len(x), 1))
        touching = (x[:, 2] < A) & (x[:, 2] > 0)
    assert touching.any() and not touching[-1]                 # it hit and it left within the run
    ratio, _ = tangential_ratio(run["force"][:, mover], normal)
    contact = np.flatnonzero(touching)
    sliding = np.abs(ratio[contact] - mu) < 1e-9                 # at the Coulomb cap
    # (the first step of the contact is at the cap: one step's slip h v_tr exceeds a cap that starts at zero)
    stick_start = 1 + int(np.argmin(sliding[1:]))
    stick_length = int(np.argmax(sliding[stick_start:]))
    assert stick_length > 0.2 * len(contact)                     # a long stick first ...
    assert sliding[stick_start + stick_length:].sum() >= 5        # ... then sliding at the cap
    inertia = 0.4 * MASS * A**2
    normal_impulse = MASS * abs((v[-1] - v[0]) @ normal[contact[0]])
    spin = np.linalg.norm(w[-1])
    assert 0.1 * a_mu_bound(normal_impulse, mu, inertia) < spin < a_mu_bound(normal_impulse, mu, inertia)


def a_mu_bound(normal_impulse, mu, inertia):
    """Coulomb's bound on the spin an impact gives: ``a mu |dP_n| / I``, rad/s."""
    return A * mu * normal_impulse / inertia


def test_a_resting_chain_slides_then_rolls_at_the_static_friction_limit(lammps_class, tmp_path):
    """Three touching spheres resting on the table under gravity, mu = 0.2 (pair and table), e = 0.5; the outer
    two start at 0.05 m/s outward along the chain, no spin. Each slides (|F_t| = mu |F_n| at the table), then
    static friction takes over (|F_t| < mu |F_n|, the contact point at rest: v = a omega to 1e-3 of v): rolling
    at 5/7 of the sliding start, the speed that conservation of the angular momentum about the contact point fixes
    (gravity and the normal force have no moment there). 5e-3: the table torque's lever is a, not the centre's
    height a - delta (delta/a = 3e-4 here), and the Mindlin spring still rings at the end (its damped oscillation,
    about 1e-3 of v). The middle sphere stays at rest (symmetry; static friction holds it)."""
    g, mu, v0 = 9.81, 0.2, 0.05
    k_table = granular.table_hertz_constant(A, E, NU)
    rest = A - (MASS * g / k_table) ** (2 / 3)          # the loaded table overlap
    positions = [[-2 * A, 0.0, rest], [0.0, 0.0, rest], [2 * A, 0.0, rest]]
    velocities = [[-v0, 0.0, 0.0], [0.0, 0.0, 0.0], [v0, 0.0, 0.0]]
    run = run_both(lammps_class, tmp_path, positions, velocities, np.zeros((3, 3)), 1500, e=0.5, mu=mu, dt=1e-5,
                   table=True, gravity=g)
    assert_same_trajectory(run, [0, 1, 2])
    x, v, w = (run["lammps"][:, q] for q in range(3))
    table_force = run["force"][:, 2] - [0.0, 0.0, -MASS * g]   # the right sphere: its pair contact opened at once
    ratio, _ = tangential_ratio(table_force, np.tile([0.0, 0.0, 1.0], (len(x), 1)))
    sliding = np.abs(ratio - mu) < 1e-9
    assert sliding[1:20].all() and not sliding[-200:].any()
    # the contact point at rest at the end: v_x = a omega_y (the sphere moving +x rolls with omega_y > 0)
    assert abs(v[-1, 2, 0] - A * w[-1, 2, 1]) < 1e-3 * v0
    assert v[-1, 2, 0] == pytest.approx(5 / 7 * v0, rel=5e-3)
    assert v[-1, 0, 0] == pytest.approx(-5 / 7 * v0, rel=5e-3)
    assert np.abs(v[:, 1]).max() < 1e-9 * v0 and np.abs(w[:, 1]).max() < 1e-9 * v0 / A
