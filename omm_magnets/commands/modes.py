"""``omm-magnets modes ring``: linear in-plane normal modes of a ring of N magnetic spheres.

Prints ``Omega N^2`` of the prolate-oblate (n = 2) mode, the lowest few modes and the paper's continuum
value 8.944; ``--json`` prints the same as one JSON object (keys ``Omega_N2``, ``modes``,
``Omega_N2_continuum``, ...).  Frequencies are natural: ``Omega = sqrt(mu0 rho) a omega / B``; given a
radius, remanence and density the angular frequency in rad/s is ``Omega / tau``, ``tau = a sqrt(mu0 rho)/B``,
and is printed as well.
"""
from __future__ import annotations

import json
import math

from ..arguments import bounded, physical
from ..checkpoint import run_options_of
from ..errors import require
from ..theory import ring_modes as rm
from ..units import DEFAULT_DENSITY, SphereUnits
from ..validation import MODES_SECONDS_PER_N3, RING_MODES_BYTES_PER_N2, job_estimate


#: Largest ring the dense normal-mode problem takes here.
MAX_RING = 2000


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "modes", help="linear normal modes (ring: Omega N^2 of the n = 2 mode)",
        description="Linear in-plane normal modes of a ring of touching magnetic spheres on a smooth table.")
    parser.add_argument("system", choices=["ring"], help="which assembly (only 'ring' so far)")
    parser.add_argument("--n", type=int, required=True, help="number of spheres N (>= 4)")
    parser.add_argument("--contact", choices=["constraint", "hertz"], default="constraint",
                        help="rigid contacts as constraints (default) or Hertz springs F = k delta^1.5")
    # above 1e10 the stiff springs' eigenvalues swamp the soft modes' in double precision: Omega N^2 at N = 8 is
    # 1.3e-6 from the constraint limit at 1e10, already -3e-6 (the wrong side) at 1e12 and 6e-5 off at 1e14
    parser.add_argument("--contact-stiffness", type=bounded(float, 0.0, 1e10), default=None, metavar="K_NATURAL",
                        help="Hertz constant in natural units k mu0 / (B^2 sqrt(a)) (k in N/m^1.5), in (0, 1e10] "
                             "(beyond that use --contact constraint, its limit); default for --contact hertz: "
                             "NdFeB spheres of the given --radius and --remanence (7e4 for 3 mm, 1.195 T)")
    parser.add_argument("--dipoles", choices=["free", "clamped"], default="free",
                        help="dipole angle free to tilt (the sphere's own rotation; default) or clamped to the tangent")
    parser.add_argument("--no-rotational-inertia", action="store_true",
                        help="drop the spheres' moment of inertia (2/5) m a^2 (diagnostic variant)")
    parser.add_argument("--count", type=int, default=8, help="how many of the lowest non-rigid modes to list")
    parser.add_argument("--radius", type=physical("radius"), default=3e-3, help="sphere radius a, m (for SI output)")
    parser.add_argument("--remanence", type=physical("remanence"), default=1.195,
                        help="remanence B, T (for SI output)")
    parser.add_argument("--density", type=physical("density"), default=DEFAULT_DENSITY,
                        help="density rho, kg/m^3 (for SI output)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.set_defaults(func=run_modes)


def _result(args) -> dict:
    require(args.n >= 4, "--n", "an integer >= 4", args.n)
    # a dense eigenproblem of 3N coordinates: N = 2000 is 2.6 GB and about an hour here; 20000 would be 29 GB
    require(args.n <= MAX_RING, "--n", f"an integer in [4, {MAX_RING}] (the dense normal-mode problem needs (3N)^2 "
            f"doubles)", args.n)
    job_estimate("--n", f"the normal modes of the ring of N = {args.n}", MODES_SECONDS_PER_N3 * float(args.n)**3,
                 RING_MODES_BYTES_PER_N2 * float(args.n)**2, validate_only=run_options_of(args).validate_only)
    require(args.count >= 1, "--count", "an integer >= 1", args.count)
    for name in ("radius", "remanence", "density"):
        value = getattr(args, name)
        require(math.isfinite(value) and value > 0, f"--{name}", "a finite number > 0", value)
    units = SphereUnits(args.radius, args.remanence, args.density)
    stiffness = args.contact_stiffness
    if args.contact == "hertz" and stiffness is None:
        stiffness = rm.ndfeb_contact_stiffness_natural(args.radius, args.remanence)
    if stiffness is not None:
        require(math.isfinite(stiffness) and stiffness > 0, "--contact-stiffness", "a finite number > 0", stiffness)
    ring = rm.ring_normal_modes(args.n, contact=args.contact,
                                contact_stiffness=stiffness if args.contact == "hertz" else None,
                                dipoles=args.dipoles, rotational_inertia=not args.no_rotational_inertia)
    n2 = ring.mode(2)
    rigid = ring.of_kind("rigid")
    return {
        "system": "ring",
        "N": args.n,
        "contact": args.contact,
        "contact_stiffness_natural": stiffness if args.contact == "hertz" else None,
        "equilibrium_spacing": ring.spacing,
        "contact_force_natural": ring.multiplier,
        "dipoles": args.dipoles,
        "rotational_inertia": not args.no_rotational_inertia,
        "Omega": n2.Omega,
        "Omega_N2": n2.Omega_N2,
        "Omega_N2_continuum": rm.OMEGA_N2_CONTINUUM,
        "ratio_to_continuum": n2.Omega_N2 / rm.OMEGA_N2_CONTINUUM,
        "omega_rad_s": n2.Omega / units.time,
        "frequency_hz": n2.Omega / units.time / (2.0 * math.pi),
        "units": {"radius_m": args.radius, "remanence_T": args.remanence, "density_kg_m3": args.density,
                  "time_s": units.time, "Omega": "sqrt(mu0 rho) a omega / B"},
        "zero_modes": {"count": len(rigid), "max_abs_Omega": max((abs(m.Omega) for m in rigid), default=0.0)},
        "modes": [m.summary() for m in ring.lowest(args.count)],
    }


def run_modes(args) -> int:
    result = _result(args)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"ring of N = {result['N']} spheres, contact = {result['contact']}, dipoles = {result['dipoles']}, "
          f"rotational inertia = {'on' if result['rotational_inertia'] else 'off'}")
    print(f"n = 2 mode: Omega N^2 = {result['Omega_N2']:.6f}   (paper, continuum: "
          f"{result['Omega_N2_continuum']:.6f}; ratio {result['ratio_to_continuum']:.5f})")
    print(f"            omega = {result['omega_rad_s']:.3f} rad/s = {result['frequency_hz']:.3f} Hz for "
          f"a = {args.radius * 1e3:g} mm, B = {args.remanence:g} T, rho = {args.density:g} kg/m^3")
    print(f"zero modes: {result['zero_modes']['count']} (max |Omega| {result['zero_modes']['max_abs_Omega']:.1e})")
    print(f"{'n':>3} {'kind':>8} {'Omega':>12} {'Omega N^2':>12} {'purity':>8} {'transl.KE':>9} {'tilt rms':>9}")
    for mode in result["modes"]:
        shape = mode["shape"]
        print(f"{mode['n']:>3} {mode['kind']:>8} {mode['Omega']:12.6f} {mode['Omega_N2']:12.4f} "
              f"{shape['purity']:8.4f} {shape['translational_fraction']:9.4f} {shape['tilt_rms']:9.2e}")
    return 0
