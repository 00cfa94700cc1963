"""A run's trajectory in the formats of the field: extended XYZ (ASE, OVITO) and the LAMMPS text dump.

Every frame carries each sphere's centre (m), magnetic dipole moment vector ``m_i = |m_i| m_hat_i`` (A m^2: what
OVITO draws as arrows, and what LAMMPS's ``atom_style dipole`` calls ``mu``), velocity (m/s), angular velocity
(rad/s) and radius (m), and the frame's time (s); the units are SI, as written in each file:

* ``extxyz``: one file ``trajectory.extxyz``, one block a frame; the comment line is ASE's ``key=value`` form with
  ``Properties=species:S:1:pos:R:3:dipoles:R:3:velo:R:3:omega:R:3:radius:R:1`` (OVITO maps ``pos``, ``velo``,
  ``radius``, ``dipoles`` and ``omega`` to its Position, Velocity, Radius, Dipole Orientation and Angular Velocity),
  ``Time`` (s), ``Step`` and ``Units``;
* ``lammps-dump``: one file ``trajectory.lammpstrj``, LAMMPS's ``dump custom`` text with ``ITEM: TIME`` (as
  ``dump_modify time yes``), ``ITEM: UNITS si`` once at the top (as ``dump_modify units yes``) and the columns
  ``id type x y z mux muy muz vx vy vz omegax omegay omegaz radius``; the box bounds enclose the spheres.

Species/type: ``Nd`` (type 1) for a magnet (NdFeB), ``X`` (type 2, ASE's dummy element) for a non-magnetic sphere.
"""
from __future__ import annotations

import contextlib

from pathlib import Path

import numpy as np

from .errors import InputError
from .trajectory import load_trajectory
from .units import SphereUnits

FORMATS = {"extxyz": "trajectory.extxyz", "lammps-dump": "trajectory.lammpstrj"}
UNITS = "pos=m dipoles=A*m^2 velo=m/s omega=rad/s radius=m Time=s"


def per_sphere(trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Each sphere's radius (m) and dipole moment (A m^2), from the run's parameters (the per-sphere values of a
    polydisperse run, else the one sphere's)."""
    n = trajectory.n_spheres
    parameters = trajectory.parameters
    radii = np.asarray(parameters.get("sphere_radii", [trajectory.radius] * n), dtype=float)
    remanences = np.asarray(parameters.get("sphere_remanences", [trajectory.remanence] * n), dtype=float)
    reference = SphereUnits(trajectory.radius, trajectory.remanence, trajectory.density)
    moments = reference.dipole_moment * (radii / reference.radius) ** 3 * (remanences / reference.remanence)
    return radii, moments


def _frames(trajectory):
    n = trajectory.n_spheres
    zeros = np.zeros((trajectory.n_frames, n, 3))
    velocities = trajectory.velocities if trajectory.velocities is not None else zeros
    spins = trajectory.angular_velocities if trajectory.angular_velocities is not None else zeros
    steps = trajectory.step if trajectory.step is not None else np.arange(trajectory.n_frames)
    return velocities, spins, steps


def write_extxyz(trajectory, path: Path) -> None:
    radii, moments = per_sphere(trajectory)
    velocities, spins, steps = _frames(trajectory)
    species = np.where(moments > 0, "Nd", "X")
    properties = "species:S:1:pos:R:3:dipoles:R:3:velo:R:3:omega:R:3:radius:R:1"
    with open(path, "w") as stream:
        for k in range(trajectory.n_frames):
            stream.write(f"{trajectory.n_spheres}\n")
            stream.write(f'Properties={properties} Time={float(trajectory.time[k])!r} Step={int(steps[k])} '
                         f'Units="{UNITS}" pbc="F F F"\n')
            dipoles = trajectory.directions[k] * moments[:, None]
            for i in range(trajectory.n_spheres):
                values = np.concatenate([trajectory.positions[k, i], dipoles[i], velocities[k, i], spins[k, i],
                                         [radii[i]]])
                stream.write(species[i] + " " + " ".join(repr(float(v)) for v in values) + "\n")


def write_lammps_dump(trajectory, path: Path) -> None:
    radii, moments = per_sphere(trajectory)
    velocities, spins, steps = _frames(trajectory)
    types = np.where(moments > 0, 1, 2)
    with open(path, "w") as stream:
        for k in range(trajectory.n_frames):
            x = trajectory.positions[k]
            low, high = (x - radii[:, None]).min(axis=0), (x + radii[:, None]).max(axis=0)
            if k == 0:                               # as LAMMPS: the units once, at the top
                stream.write("ITEM: UNITS\nsi\n")
            stream.write(f"ITEM: TIME\n{float(trajectory.time[k])!r}\nITEM: TIMESTEP\n{int(steps[k])}\n"
                         f"ITEM: NUMBER OF ATOMS\n{trajectory.n_spheres}\nITEM: BOX BOUNDS ff ff ff\n")
            for d in range(3):
                stream.write(f"{float(low[d])!r} {float(high[d])!r}\n")
            stream.write("ITEM: ATOMS id type x y z mux muy muz vx vy vz omegax omegay omegaz radius\n")
            dipoles = trajectory.directions[k] * moments[:, None]
            for i in range(trajectory.n_spheres):
                values = np.concatenate([x[i], dipoles[i], velocities[k, i], spins[k, i], [radii[i]]])
                stream.write(f"{i + 1} {types[i]} " + " ".join(repr(float(v)) for v in values) + "\n")


WRITERS = {"extxyz": write_extxyz, "lammps-dump": write_lammps_dump}


def export_run(directory, fmt: str, output=None) -> Path:
    """Write ``directory/trajectory.h5`` as ``fmt`` (:data:`FORMATS`) to ``output`` (default beside it, the
    format's file name); returns the path written. The file is written whole to a temporary name and then moved,
    so a failed export leaves no partial file and an existing one unchanged until the new one is complete."""
    directory = Path(directory)
    if fmt not in FORMATS:
        raise InputError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    source = directory / "trajectory.h5"
    if not source.is_file():
        raise InputError(f"DIR: {directory} holds no trajectory.h5 of an omm-magnets run")
    try:
        trajectory = load_trajectory(source)
        per_sphere(trajectory)
    except (ValueError, TypeError, AttributeError) as error:    # a header edited by hand, refused as analyze does
        raise InputError(f"DIR: {source}: its recorded parameters are not what a run writes ({type(error).__name__}: "
                         f"{str(error)[:160]}); the file was edited: run it again with --overwrite") from None
    target = Path(output) if output is not None else directory / FORMATS[fmt]
    partial = target.with_name(target.name + ".partial")
    try:
        WRITERS[fmt](trajectory, partial)
        partial.replace(target)
    except OSError as error:
        with contextlib.suppress(OSError):      # a name too long to create is too long to remove: nothing is there
            partial.unlink(missing_ok=True)
        raise InputError(f"--output: cannot write {target}: {error.strerror or error}") from None
    return target


__all__ = ["FORMATS", "UNITS", "export_run", "per_sphere", "write_extxyz", "write_lammps_dump"]
