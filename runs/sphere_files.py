"""The files ``run spheres --input`` reads besides its CSV: a LAMMPS data file (``atom_style hybrid sphere
dipole``) and an extended XYZ file (as ``omm-magnets export`` writes it, or ASE and OVITO), each to a
:class:`SpheresInput` in SI units.

* **LAMMPS data** (``*.data``, ``*.lmp``, ``*.lammps``, ``data.*``): the ``Atoms`` section of ``hybrid sphere dipole``
  (``id type x y z diameter density q mux muy muz``, optionally image flags) or ``hybrid dipole sphere`` (``id type x y z
  q mux muy muz diameter density``), its ``# style`` comment naming which; an optional ``Velocities`` section (``id vx
  vy vz wx wy wz``). Units SI, or the style the title line names (``units si`` or ``units cgs``; cgs: cm, g/cm^3, cm/s
  and the dipole moment in emu, erg/G = 1e-3 A m^2). ``mu`` is the magnetic moment: its direction is the dipole's,
  its length the sphere's remanence ``B = mu0 |mu| / V`` (0: non-magnetic). Atoms are taken in the order of their ids.
* **Extended XYZ** (``*.xyz``, ``*.extxyz``), read by ASE (``pip install ase``), the last frame: ``pos`` (m),
  ``dipoles`` (A m^2, required: direction and remanence as above), and where present ``velo`` (m/s), ``omega``
  (rad/s), ``radius`` (m, else ``--radius``) and ``density`` (kg/m^3, else ``--density``).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omm_magnets.errors import InputError
from omm_magnets.units import MU0

#: LAMMPS unit styles read, and their factors to SI: length, density, velocity, dipole moment.
LAMMPS_UNITS = {"si": (1.0, 1.0, 1.0, 1.0), "cgs": (1e-2, 1e3, 1e-2, 1e-3)}
LAMMPS_SUFFIXES = (".data", ".lmp", ".lammps")
XYZ_SUFFIXES = (".xyz", ".extxyz")
#: Column order of each accepted Atoms style after ``id type x y z``: which columns hold diameter, density, mu.
ATOM_STYLES = {"hybrid sphere dipole": (5, 6, slice(8, 11)), "hybrid dipole sphere": (9, 10, slice(6, 9))}


@dataclass(frozen=True)
class SpheresInput:
    """What an input file gives: positions (m), directions, and optionally velocities (m/s), angular velocities
    (rad/s) and each sphere's radius (m), remanence (T) and density (kg/m^3)."""

    positions: np.ndarray
    directions: np.ndarray
    velocities: np.ndarray | None = None
    spins: np.ndarray | None = None
    radii: np.ndarray | None = None
    remanences: np.ndarray | None = None
    densities: np.ndarray | None = None


def is_lammps_data(path) -> bool:
    path = Path(path)
    return path.suffix.lower() in LAMMPS_SUFFIXES or path.name.lower().startswith("data.")


def is_xyz(path) -> bool:
    return Path(path).suffix.lower() in XYZ_SUFFIXES


def _moments_to_dipoles(moments: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directions (a non-magnetic sphere's arbitrary, +z) and remanences ``mu0 |m| / V`` (T) of moments (A m^2)."""
    length = np.linalg.norm(moments, axis=1)
    directions = np.where(length[:, None] > 0, moments / np.where(length > 0, length, 1.0)[:, None], [0.0, 0.0, 1.0])
    remanences = MU0 * length / (4.0 / 3.0 * math.pi * radii**3)
    return directions, remanences


def read_lammps_data(path) -> SpheresInput:
    """The spheres of a LAMMPS data file (module docstring)."""
    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"--input: cannot read the LAMMPS data file {path}: {error}") from None
    title = lines[0] if lines else ""
    named = re.search(r"\bunits\s+(\w+)", title)
    style = named.group(1).lower() if named else "si"
    if style not in LAMMPS_UNITS:
        raise InputError(f"--input: {path} names the LAMMPS units {style!r}; read are {', '.join(LAMMPS_UNITS)} "
                         f"(its title line 'units STYLE', SI where it names none)")
    length, density_unit, velocity_unit, moment_unit = LAMMPS_UNITS[style]
    sections, current, atom_style = {}, None, None
    for raw in lines[1:]:
        text = raw.split("#", 1)[0].strip()
        keyword = raw.strip().split("#", 1)
        if keyword[0].strip() in ("Atoms", "Velocities", "Masses", "Bonds", "Angles", "Ellipsoids"):
            current = keyword[0].strip()
            sections[current] = []
            if current == "Atoms" and len(keyword) > 1:
                atom_style = " ".join(keyword[1].split())
            continue
        if current and text:
            sections[current].append(text.split())
    if "Atoms" not in sections or not sections["Atoms"]:
        raise InputError(f"--input: {path} has no Atoms section (a LAMMPS data file of atom_style hybrid sphere "
                         f"dipole)")
    if atom_style not in ATOM_STYLES:
        raise InputError(f"--input: {path}: Atoms # {atom_style} is not read; the Atoms section must say "
                         f"'# hybrid sphere dipole' (id type x y z diameter density q mux muy muz) or "
                         f"'# hybrid dipole sphere'")
    diameter_column, density_column, moment_columns = ATOM_STYLES[atom_style]
    try:
        rows = np.array([[float(v) for v in row[:11]] for row in sections["Atoms"]])
    except ValueError as error:
        raise InputError(f"--input: {path}: an Atoms line is not numeric ({error})") from None
    if rows.ndim != 2 or rows.shape[1] != 11:
        raise InputError(f"--input: {path}: every Atoms line of {atom_style} needs 11 values (id type x y z ...), "
                         f"one has {min(len(r) for r in sections['Atoms'])}")
    if not np.all(np.isfinite(rows)):
        raise InputError(f"--input: {path}: an Atoms value is not a finite number")
    order = np.argsort(rows[:, 0], kind="stable")
    ids = rows[order, 0].astype(int)
    rows = rows[order]
    diameters = rows[:, diameter_column] * length
    if np.any(diameters <= 0):
        k = int(np.flatnonzero(diameters <= 0)[0])
        raise InputError(f"--input: {path}: atom {ids[k]} has diameter {rows[k, diameter_column]:g}; a sphere needs "
                         f"a diameter > 0 (then its next value is its density)")
    densities = rows[:, density_column] * density_unit
    if np.any(densities <= 0):
        k = int(np.flatnonzero(densities <= 0)[0])
        raise InputError(f"--input: {path}: atom {ids[k]} has density {rows[k, density_column]:g}; it must be > 0")
    radii = diameters / 2.0
    directions, remanences = _moments_to_dipoles(rows[:, moment_columns] * moment_unit, radii)
    velocities = spins = None
    if sections.get("Velocities"):
        try:
            table = {int(row[0]): [float(v) for v in row[1:7]] for row in sections["Velocities"]}
        except (ValueError, IndexError) as error:
            raise InputError(f"--input: {path}: a Velocities line is not 'id vx vy vz wx wy wz' ({error})") from None
        missing = [i for i in ids if i not in table or len(table[i]) != 6]
        if missing:
            raise InputError(f"--input: {path}: the Velocities section lacks atom {missing[0]} (or its "
                             f"'vx vy vz wx wy wz')")
        values = np.array([table[i] for i in ids])
        velocities, spins = values[:, :3] * velocity_unit, values[:, 3:6]
    return SpheresInput(rows[:, 2:5] * length, directions, velocities, spins, radii, remanences, densities)


def read_extxyz(path, radius: float, density: float) -> SpheresInput:
    """The last frame of an extended XYZ file (module docstring); ``radius`` (m) and ``density`` (kg/m^3) where
    the file gives none."""
    try:
        import ase.io
    except ImportError:
        raise InputError("--input: reading an extended XYZ file needs ASE (pip install ase)") from None
    try:
        atoms = ase.io.read(str(path), index=-1, format="extxyz")
    except FileNotFoundError:
        raise InputError(f"--input: cannot read {path}: no such file") from None
    except Exception as error:  # noqa: BLE001 - ASE raises many kinds for a malformed file
        raise InputError(f"--input: {path} is not an extended XYZ file ASE reads ({error})") from None
    arrays = atoms.arrays
    if "dipoles" not in arrays:
        raise InputError(f"--input: {path} has no 'dipoles' column (the magnetic moment, A m^2, of each sphere: "
                         f"Properties=...:dipoles:R:3:...); its columns are {', '.join(arrays)}")
    n = len(atoms)
    radii = np.asarray(arrays["radius"], float) if "radius" in arrays else np.full(n, float(radius))
    densities = np.asarray(arrays["density"], float) if "density" in arrays else None
    for name, values in (("radius", radii), ("density", densities)):
        if values is not None and not np.all(np.isfinite(values) & (values > 0)):
            raise InputError(f"--input: {path}: every {name} must be a finite number > 0")
    moments = np.asarray(arrays["dipoles"], float)
    directions, remanences = _moments_to_dipoles(moments, radii)
    return SpheresInput(np.array(atoms.positions, float), directions,
                        np.array(arrays["velo"], float) if "velo" in arrays else None,
                        np.array(arrays["omega"], float) if "omega" in arrays else None,
                        radii if "radius" in arrays else None, remanences, densities)


__all__ = ["SpheresInput", "read_lammps_data", "read_extxyz", "is_lammps_data", "is_xyz", "LAMMPS_UNITS"]
