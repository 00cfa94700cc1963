"""Scene ``column``: relax a clamped vertical column under gravity and report whether it stands or buckles.

``omm-magnets run column --n N --radius M --remanence T --density KG_M3 --out DIR`` minimises the energy
(all-pairs dipoles + gravity, contacts held, dipoles free) from the paper's pi/100 tilt, writes
``DIR/summary.json`` and a picture of the shape ``DIR/shape.png``, and prints the verdict.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from omm_magnets.errors import require

SCENE = "column"


def add_arguments(parser) -> None:
    parser.add_argument("--n", type=int, required=True, help="spheres, the clamped one included (>= 2)")
    parser.add_argument("--radius", type=float, default=2.5e-3, help="sphere radius, m (default 2.5e-3)")
    parser.add_argument("--remanence", type=float, default=1.195, help="remanent field B, T (default 1.195)")
    parser.add_argument("--density", type=float, default=7500.0, help="density, kg/m^3 (default 7500)")
    parser.add_argument("--gravity", type=float, default=9.81, help="gravity along -z, m/s^2 (default 9.81)")
    parser.add_argument("--tilt", type=float, default=math.pi / 100, help="initial tilt, rad (default pi/100)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")


def plot_shape(relaxed, column, path) -> None:
    """Draw the relaxed column (spheres and dipole arrows) in mm, with the straight column faint behind it."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    a_mm = column.radius * 1e3
    fig, ax = plt.subplots(figsize=(4, 6))
    for k in range(column.n):
        ax.add_patch(plt.Circle((0.0, 2 * k * a_mm), a_mm, fill=False, ec="0.85", lw=0.8))
    xz = relaxed.centres * a_mm
    for k, (x, z) in enumerate(xz):
        ax.add_patch(plt.Circle((x, z), a_mm, fc="tab:red" if k == 0 else "0.6", ec="k", lw=0.8, alpha=0.9))
    phi = relaxed.dipole_angles
    ax.quiver(xz[:, 0], xz[:, 1], np.sin(phi), np.cos(phi), angles="xy", scale_units="xy", scale=1 / (1.4 * a_mm),
              pivot="middle", color="k", width=0.006)
    verdict = "buckles" if relaxed.buckled else "stands"
    ax.set_title(f"N = {column.n}, G = {column.G:.3g}: {verdict}\ntip deflection {relaxed.tip_deflection:.3g} a",
                 fontsize=9)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args) -> int:
    from omm_magnets.analysis.buckling import critical_g, relax_column
    from omm_magnets.systems.column import MagneticColumn

    require(math.isfinite(args.tilt) and 0 < abs(args.tilt) < math.pi / 4, "--tilt",
            "a non-zero angle below pi/4 in magnitude (rad)", args.tilt)
    column = MagneticColumn(args.n, args.radius, args.remanence, args.density, args.gravity)
    relaxed = relax_column(column.n, column.G, tilt=args.tilt)
    threshold = critical_g(column.n)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "scene": SCENE,
        "parameters": column.describe(),
        "method": "energy minimisation (trust-exact, exact Hessian) over bond and dipole angles, "
                  f"start tilted by {args.tilt} rad",
        "outcome": "buckles" if relaxed.buckled else "stands",
        "tip_deflection_a": relaxed.tip_deflection,
        "tip_deflection_m": relaxed.tip_deflection * column.radius,
        "energy_E0": relaxed.energy,
        "energy_J": relaxed.energy * column.units.energy,
        "converged": relaxed.converged,
        "min_hessian_eigenvalue_E0": relaxed.min_eigenvalue,
        "exact_G_c": threshold.g_c,
        "linear_stability_predicts": "buckles" if column.G > threshold.g_c else "stands",
        "paper_predicts": "buckles" if column.paper_predicts_buckling() else "stands",
        "shape_centres_a": relaxed.centres.tolist(),
        "shape_dipole_angles_rad": relaxed.dipole_angles.tolist(),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_shape(relaxed, column, out / "shape.png")
    print(f"column of N = {column.n}: G = {column.G:.6g} (exact G_c = {threshold.g_c:.6g}, "
          f"paper N_c = {column.paper_critical_n():.3f})")
    print(f"{summary['outcome']}: tip deflection {relaxed.tip_deflection:.4g} a = "
          f"{summary['tip_deflection_m'] * 1e3:.4g} mm; energy {relaxed.energy:.8g} E0")
    print(f"wrote {out / 'summary.json'} and {out / 'shape.png'}")
    return 0
