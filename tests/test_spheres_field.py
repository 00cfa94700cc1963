"""A uniform field that changes in time (issue 30): rotating (``--field-rotating B f axis``) or read from a CSV
``B(t)``, a time-dependent term of both integrators (the CustomIntegrator and the native step), checked against an
exact solution, against each other, and the table against the formula it samples."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omm_magnets.assembly import SphereAssembly
from omm_magnets.cli import main as cli_main
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.terms import Dipoles, HertzContact, RotatingField, TabulatedField
from omm_magnets.trajectory import load_trajectory

FREQUENCY, AMPLITUDE, DT = 5.0, 1e-3, 1e-5


def run(terms, assembly, integrator, steps):
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator=integrator))
    assert msys.integrator == integrator and msys.time_dependent
    simulation = create_simulation(msys, dt=DT)
    simulation.step(steps)
    return msys.read_state(simulation.context), simulation


@pytest.mark.parametrize("integrator", ["custom", "native"])
def test_a_dipole_spinning_with_the_field_follows_it_exactly(integrator):
    """A free sphere whose dipole points along the field and which spins at the field's angular velocity is an
    exact solution with no torque: m(t) = B(t)/|B|. Both steps rotate m by exactly omega dt and evaluate the field
    at t + dt, so the torque stays zero to round-off over 1000 steps (direction to 1e-10); a field evaluated one step
    late would give the torque m B sin(omega dt) and a lag of 5e-4 rad by then."""
    omega = 2 * math.pi * FREQUENCY
    field = RotatingField(amplitude=AMPLITUDE, frequency=FREQUENCY, axis=(0.0, 0.0, 1.0))
    assert np.allclose(field.field, [AMPLITUDE, 0, 0])           # the axis z: from x towards y
    start = SphereAssembly([[0, 0, 0]], [field.field], 3e-3, 1.195, angular_velocities=[[0, 0, omega]])
    state, simulation = run([Dipoles(), field], start, integrator, 1000)
    t = simulation.time
    assert t == pytest.approx(1000 * DT, rel=1e-12)
    assert np.abs(state.directions[0] - field.field_at(t) / AMPLITUDE).max() < 1e-10
    assert np.abs(state.angular_velocities[0] - [0, 0, omega]).max() < 1e-8 * omega


def three_magnets():
    """Three magnets 0.4 a apart with mismatched dipoles: they snap together within the run (soft Hertz contacts,
    1e6 N/m^1.5, resolved by the step), turning at up to 1000 rad/s."""
    velocities = np.random.default_rng(2).normal(0, 1e-3, (3, 3))
    return SphereAssembly.from_natural([[0, 0, 0], [2.4, 0, 0], [4.8, 0.3, 0]], [[1, 0, 0], [1, 0.1, 0], [0, 1, 0]],
                                       3e-3, 1.195, velocities=velocities)


def test_both_integrators_step_the_rotating_field_alike():
    """Three magnets in a field of 20 mT turning at 50 Hz about (1, 1, 1): the native step and the
    CustomIntegrator, the same splitting of the same forces, agree to round-off grown over 2000 steps (1e-9 of the
    motion; measured 1e-13), the native step setting the field's time in its kernel as the CustomIntegrator does in
    a step of its own."""
    terms = [Dipoles(), HertzContact(1e6), RotatingField(amplitude=0.02, frequency=50.0, axis=(1.0, 1.0, 1.0))]
    start = three_magnets()
    custom, _ = run(terms, start, "custom", 2000)
    native, _ = run(terms, start, "native", 2000)
    motion = np.abs(custom.positions - start.positions).max()
    assert motion > 1e-3
    assert np.abs(custom.positions - native.positions).max() < 1e-9 * motion
    assert np.abs(custom.directions - native.directions).max() < 1e-9


def test_a_table_of_the_rotating_field_gives_its_trajectory():
    """A magnet at rest in a 20 mT field turning at 5 Hz (its own libration at sqrt(|m| B / I) = 840 rad/s: it
    follows the field, ringing), the field once as the formula and once as the cubic spline through samples every
    1e-4 s (omega dt = 3e-3 rad a sample): the same motion to the spline's error, (omega dt)^2 near the free ends
    at most, 1e-4 of the dipole's turn here; a table held at the first sample instead is off by the turn itself."""
    rotating = RotatingField(amplitude=0.02, frequency=FREQUENCY, axis=(0.0, 0.0, 1.0))
    times = np.arange(0.0, 0.0301, 1e-4)
    samples = np.array([rotating.field_at(t) for t in times])
    table = TabulatedField(times=tuple(times), fields=tuple(map(tuple, samples)))
    held = TabulatedField(times=tuple(times), fields=tuple(map(tuple, np.tile(samples[0], (times.size, 1)))))
    start = SphereAssembly([[0, 0, 0]], [[1, 0, 0]], 3e-3, 1.195)
    reference, _ = run([Dipoles(), rotating], start, "native", 2000)
    tabulated, _ = run([Dipoles(), table], start, "native", 2000)
    constant, _ = run([Dipoles(), held], start, "native", 2000)
    turn = np.abs(reference.directions - start.directions).max()
    assert turn > 0.5                                          # 2000 steps = 0.02 s = 0.1 turn of the field
    assert np.abs(reference.directions - tabulated.directions).max() < 1e-4 * turn
    assert np.abs(reference.directions - constant.directions).max() > 0.5 * turn
    with pytest.raises(InputError, match="evenly spaced"):
        TabulatedField(times=(0.0, 1.0, 3.0), fields=((0, 0, 0),) * 3)


def test_run_spheres_with_a_rotating_and_a_tabulated_field(tmp_path, capsys):
    (tmp_path / "s.csv").write_text("x,y,z,mx,my,mz\n0,0,0,1,0,0\n0.006,0,0,1,0,0\n")
    (tmp_path / "b.csv").write_text("t,Bx,By,Bz\n" + "".join(f"{t!r},{1e-3 * math.cos(30 * t)!r},"
                                                            f"{1e-3 * math.sin(30 * t)!r},0\n"
                                                            for t in np.linspace(0, 2e-3, 21).tolist()))
    common = ["run", "spheres", "--input", str(tmp_path / "s.csv"), "--duration", "2e-4", "--dt", "1e-6",
              "--no-pictures", "--no-progress"]
    assert cli_main(common + ["--field-rotating", "0.01", "10", "0", "0", "1", "--out", str(tmp_path / "r")]) == 0
    assert cli_main(common + ["--field-csv", str(tmp_path / "b.csv"), "--out", str(tmp_path / "c")]) == 0
    for name, term in (("r", "field"), ("c", "field")):
        trajectory = load_trajectory(tmp_path / name / "trajectory.h5")
        assert trajectory.energies[term][0] != trajectory.energies[term][-1]
    for bad, option in ((["--field-rotating", "0.01", "1e5", "0", "0", "1"], "--field-rotating"),
                        (["--field-rotating", "0.01", "10", "0", "0", "0"], "--field-rotating"),
                        (["--field-rotating", "0.01", "10", "0", "0", "1", "--field", "0", "0", "1e-3"], "--field"),
                        (["--field-csv", str(tmp_path / "b.csv"), "--duration", "3e-3"], "--field-csv")):
        assert cli_main(common + bad + ["--out", str(tmp_path / "refused")]) == 2
        assert option in capsys.readouterr().err
        assert not (tmp_path / "refused").exists()
