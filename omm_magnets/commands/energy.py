"""``omm-magnets energy chain|ring|lattice|helix``: exact magnetic energies of touching-sphere structures.

Energies are printed in natural units ``E0 = B^2 a^3 / mu0`` and, for the sphere given by ``--radius`` and
``--remanence`` (SI; default the paper's 2.5 mm, 1.195 T), in joules.
"""
from __future__ import annotations

import json
import math

from omm_magnets.theory import energetics as en
from omm_magnets.dipolar import dipole_energy
from omm_magnets.engine import dipole_energy_openmm
from omm_magnets.errors import InputError, require
from omm_magnets.systems.geometry import ring_of_spheres, straight_chain
from omm_magnets.systems.helix import contact_helix, finite_helix
from omm_magnets.systems.lattice import lattice_patch
from omm_magnets.arguments import physical
from omm_magnets.checkpoint import run_options_of
from omm_magnets.units import SphereUnits
from omm_magnets.validation import (HELIX_SECONDS_PER_N2, LATTICE_BYTES_PER_L4, LATTICE_SECONDS_PER_L4,
                                    MAX_JOB_SECONDS, job_estimate)

SYSTEMS = ("chain", "ring", "lattice", "helix")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "energy",
        help="exact dipolar energy of a chain, ring, triangular sheet or helical cylinder",
        description="Exact dipolar energy (E0 = B^2 a^3/mu0 units) of touching spheres. chain: --n spheres "
                    "(omit for the infinite chain, per sphere); ring: --n spheres, tangent dipoles; lattice: "
                    "triangular sheet, dipoles along a row (omit --n for the infinite sheet, or --n N for an N x N "
                    "patch); helix: --n spheres per turn, --p spheres (omit for the infinite helix).",
    )
    p.add_argument("system", choices=SYSTEMS)
    p.add_argument("--n", type=int, default=None, help="spheres (chain, ring), patch side (lattice), spheres per "
                                                       "turn (helix)")
    p.add_argument("--p", type=int, default=None, help="helix only: spheres in a finite helix (omit: infinite)")
    p.add_argument("--pitch", choices=("tangent", "relaxed"), default="tangent",
                   help="helix only: dipoles along the helix tangent (default) or at the screw-symmetric optimum")
    p.add_argument("--radius", type=physical("radius"), default=2.5e-3, help="sphere radius a, m (default 2.5e-3)")
    p.add_argument("--remanence", type=physical("remanence"), default=1.195,
                   help="remanence B = mu0 M, T (default 1.195)")
    p.add_argument("--openmm", action="store_true",
                   help="also evaluate finite structures through the OpenMM engine (dipole_energy_openmm)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--force", action="store_true",
                   help=f"run even when the estimate exceeds {MAX_JOB_SECONDS / 3600:g} h (it is printed first for "
                        f"any job over a minute or a GB)")
    p.set_defaults(func=main)


def _chain(n):
    if n is None:
        return {"n": None, "energy_per_sphere": en.INFINITE_CHAIN_ENERGY_PER_SPHERE, "energy_total": None}
    require(n >= 1, "--n", "an integer >= 1 for a chain", n)
    total = en.chain_energy(n)
    return {"n": n, "energy_per_sphere": total / n, "energy_total": total,
            "energy_per_sphere_infinite": en.INFINITE_CHAIN_ENERGY_PER_SPHERE}


def _ring(n):
    require(n is not None and n >= 2, "--n", "an integer >= 2 for a ring", n)
    total = en.ring_energy(n)
    return {"n": n, "energy_per_sphere": total / n, "energy_total": total,
            "delta_u_infinite_chain": en.ring_excess_energy(n),
            "delta_u_finite_chain": en.ring_excess_over_finite_chain(n),
            "delta_u_asymptotic": float(en.ring_excess_asymptotic(n)),
            "ftilde": en.ftilde(n), "ftilde_limit": en.K_EFF_NATURAL}


def _lattice(n):
    infinite = en.lattice_energy_per_sphere()
    result = {"n": n, "energy_per_sphere": infinite, "energy_total": None, "alpha": en.alpha_from_energy(infinite),
              "alpha_paper": en.PAPER_ALPHA}
    if n is not None:
        require(n >= 1, "--n", "an integer >= 1 (side of the lattice patch)", n)
        positions, directions = lattice_patch(n, n)
        total = float(dipole_energy(positions, directions))
        result.update(energy_per_sphere=total / n**2, energy_total=total, energy_per_sphere_infinite=infinite)
    return result


def _helix(n, p, pitch_mode):
    require(n is not None and n >= 2, "--n", "an integer >= 2 (spheres per turn)", n)
    helix = contact_helix(n)
    pitch = en.relaxed_helix_pitch(n)[0] if pitch_mode == "relaxed" else helix.tangent_pitch
    infinite = en.infinite_helix_energy(n, pitch)
    gain = en.INFINITE_CHAIN_ENERGY_PER_SPHERE - infinite.value
    result = {"n": n, "p": p, "radius": helix.radius, "twist": helix.twist, "rise": helix.rise,
              "dipole_pitch": pitch, "dipole_pitch_mode": pitch_mode,
              "energy_per_sphere": infinite.value, "energy_total": None, "tail_error": infinite.tail_error,
              "energy_per_sphere_paper": float(en.paper_helix_energy_per_sphere(n)),
              "energy_gain_per_sphere": gain,
              "v_inf_squared": float(en.terminal_velocity_squared(gain)),
              "v_inf_squared_paper": float(en.paper_terminal_velocity_squared(n))}
    if p is not None:
        require(p >= 1, "--p", "an integer >= 1", p)
        total = en.finite_helix_energy(n, p, pitch)
        result.update(energy_per_sphere=total / p, energy_total=total, energy_per_sphere_infinite=infinite.value)
    return result


def _structure(args):
    """Positions and directions (natural units) of the finite structure, for the OpenMM cross-check."""
    if args.system == "chain":
        return straight_chain(args.n)
    if args.system == "ring":
        return ring_of_spheres(args.n)
    if args.system == "lattice":
        return lattice_patch(args.n, args.n)
    pitch = en.relaxed_helix_pitch(args.n)[0] if args.pitch == "relaxed" else None
    return finite_helix(args.n, args.p, pitch)


def _estimate(args) -> None:
    """The two sums that grow beyond a minute (the infinite helix's lattice sums, an L x L sheet's dense pairs):
    their estimate first, refused beyond the job limit without --force."""
    if args.n is None or args.n < 1:
        return
    if args.system == "helix":
        job_estimate("--n", f"the infinite helix of {args.n} spheres a turn", HELIX_SECONDS_PER_N2 * args.n**2, 0.0,
                     force=args.force, validate_only=run_options_of(args).validate_only)
    elif args.system == "lattice":
        job_estimate("--n", f"the {args.n} x {args.n} sheet's pair sums", LATTICE_SECONDS_PER_L4 * args.n**4,
                     LATTICE_BYTES_PER_L4 * float(args.n)**4, force=args.force,
                     validate_only=run_options_of(args).validate_only)


def main(args) -> int:
    require(args.radius > 0 and math.isfinite(args.radius), "--radius", "a finite length > 0 (m)", args.radius)
    require(args.remanence > 0 and math.isfinite(args.remanence), "--remanence", "a finite field > 0 (T)",
            args.remanence)
    if args.system != "helix" and args.p is not None:
        raise InputError(f"--p applies to helix only, got --p {args.p} for {args.system}")
    finite = args.p is not None if args.system == "helix" else (args.system == "ring" or args.n is not None)
    if args.openmm and not finite:                # before the sums, which can take minutes
        raise InputError("--openmm needs a finite structure: give --n (chain, lattice) or --p (helix)")
    _estimate(args)
    if args.system == "chain":
        result = _chain(args.n)
    elif args.system == "ring":
        result = _ring(args.n)
    elif args.system == "lattice":
        result = _lattice(args.n)
    else:
        result = _helix(args.n, args.p, args.pitch)
    result = {"system": args.system, **result}
    e0 = SphereUnits(args.radius, args.remanence).energy
    result["energy_unit_joule"] = e0
    if args.openmm:                               # a finite structure: checked before the sums
        positions, directions = _structure(args)
        result["energy_total_openmm"] = float(dipole_energy_openmm(positions, directions, platform="Reference"))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_text(result, e0)
    return 0


def _print_text(result, e0):
    print(f"system: {result['system']}" + (f", n = {result['n']}" if result["n"] is not None else " (infinite)")
          + (f", p = {result['p']}" if result.get("p") is not None else ""))
    for key, value in result.items():
        if key in ("system", "n", "p", "energy_unit_joule") or value is None or isinstance(value, str):
            continue
        joule = f"   ({value * e0:.6e} J)" if key.startswith("energy") or key.startswith("delta_u") else ""
        print(f"  {key:28s} {value: .15g}{joule}")
    print(f"  E0 = B^2 a^3 / mu0 = {e0:.6e} J")
