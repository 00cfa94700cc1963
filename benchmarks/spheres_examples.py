r"""The worked examples of ``run spheres`` (issue 30, docs/spheres.md): writes their CSVs into
``systems/examples/`` (the TOML scene files beside them are written by hand) and, with ``--figures``, runs each
scene file and draws its first and last frames into ``docs/figures/spheres_<name>.png``.

    python benchmarks/spheres_examples.py [--figures] [--out out/spheres_examples]

The examples (a = 3 mm NdFeB magnets, 1.195 T, 7500 kg/m^3, the granular law at E = 1 GPa unless noted):

* ``ring_closing``: a chain of 12 magnets laid as an open ring (an arc of the 13-sphere ring, one sphere missing,
  dipoles head to tail) dropped from 0.5 mm onto a table; its ends pull together and it closes.
* ``cube_knocked``: a 3 x 3 x 3 cube of magnets (vertical chains, neighbouring columns anti-parallel) on the
  table; its top layer is pushed sideways at 1 m/s and the cube tips over.
* ``chain_rotating_field``: a chain of 6 magnets free in space in a 10 mT field turning at 2 Hz about z (a drag
  of 20/s): it turns with the field as one body.
* ``mixed_chain``: a chain of 6 magnets on the table hit end-on by 3 steel balls (a = 2.5 mm, remanence 0,
  7850 kg/m^3) rolling at 0.3 m/s. The model gives steel no induced moment: the balls interact by contact only.
"""
from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "systems" / "examples"
FIGURES = ROOT / "docs" / "figures"
A = 3e-3
NAMES = ("ring_closing", "cube_knocked", "chain_rotating_field", "mixed_chain")


def write_csv(path, positions, directions, velocities=None, radii=None, remanences=None, densities=None):
    columns = ["x", "y", "z", "mx", "my", "mz"]
    blocks = [np.asarray(positions, float), np.asarray(directions, float)]
    if velocities is not None:
        columns += ["vx", "vy", "vz"]
        blocks.append(np.asarray(velocities, float))
    for name, values in (("radius", radii), ("remanence", remanences), ("density", densities)):
        if values is not None:
            columns.append(name)
            blocks.append(np.asarray(values, float)[:, None])
    table = np.hstack(blocks)
    lines = [",".join(columns)] + [",".join(repr(float(v)) for v in row) for row in table]
    Path(path).write_text("\n".join(lines) + "\n")


def ring_closing():
    """12 spheres on an arc of the 13-sphere contact ring (chord 2a), tangent dipoles, 0.5 mm above the table."""
    n, slots = 12, 13
    radius = A / math.sin(math.pi / slots)                 # touching neighbours: chord 2a
    phi = 2 * math.pi * np.arange(n) / slots
    positions = np.column_stack([radius * np.cos(phi), radius * np.sin(phi), np.full(n, A + 5e-4)])
    directions = np.column_stack([-np.sin(phi + math.pi / slots), np.cos(phi + math.pi / slots), np.zeros(n)])
    write_csv(EXAMPLES / "ring_closing.csv", positions, directions)


def cube_knocked():
    """3 x 3 x 3 touching magnets, vertical chains anti-parallel to their neighbours; the top layer pushed +x at 1 m/s."""
    index = np.array([(i, j, k) for i in range(3) for j in range(3) for k in range(3)], float)
    positions = 2 * A * index + [0.0, 0.0, A]
    up = np.where((index[:, 0] + index[:, 1]) % 2 == 0, 1.0, -1.0)
    directions = np.column_stack([np.zeros(27), np.zeros(27), up])
    velocities = np.zeros((27, 3))
    velocities[index[:, 2] == 2, 0] = 1.0
    write_csv(EXAMPLES / "cube_knocked.csv", positions, directions, velocities)


def chain_rotating_field():
    """6 touching magnets along x, dipoles +x (at the height of a sphere on a table; the scene has none)."""
    positions = np.column_stack([2 * A * np.arange(6), np.zeros(6), np.full(6, A)])
    write_csv(EXAMPLES / "chain_rotating_field.csv", positions, np.tile([1.0, 0, 0], (6, 1)))


def mixed_chain():
    """6 magnets along x on the table; 3 steel balls (a = 2.5 mm) in line behind its end, rolling at it."""
    b = 2.5e-3
    magnets = np.column_stack([2 * A * np.arange(6), np.zeros(6), np.full(6, A)])
    steel = np.column_stack([-A - b - 2e-3 - 2 * b * np.arange(3) - 1e-4 * np.arange(3), np.zeros(3), np.full(3, b)])
    positions = np.vstack([magnets, steel])
    directions = np.vstack([np.tile([1.0, 0, 0], (6, 1)), np.tile([0, 0, 1.0], (3, 1))])
    velocities = np.zeros((9, 3))
    velocities[6:, 0] = 0.3
    write_csv(EXAMPLES / "mixed_chain.csv", positions, directions, velocities, radii=[A] * 6 + [b] * 3,
              remanences=[1.195] * 6 + [0.0] * 3, densities=[7500] * 6 + [7850] * 3)


def draw(name, directory, path):
    """The first and the last frame seen from above and from the side, magnets red with their dipoles, steel grey,
    the centres' paths in blue on the last."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from omm_magnets.trajectory import load_trajectory

    trajectory = load_trajectory(Path(directory) / "trajectory.h5")
    n = trajectory.n_spheres
    radii = np.asarray(trajectory.parameters.get("sphere_radii", [trajectory.radius] * n))
    magnetic = np.asarray(trajectory.parameters.get("sphere_remanences", [trajectory.remanence] * n)) > 0
    figure, axes = plt.subplots(1, 4, figsize=(14, 3.6))
    for column, (frame, label) in enumerate(((0, "start"), (-1, "end"))):
        for row, (u, v, plane) in enumerate(((0, 1, "top (x, y)"), (0, 2, "side (x, z)"))):
            ax = axes[2 * column + row]
            x = trajectory.positions[frame] * 1e3
            d = trajectory.directions[frame]
            for i in np.argsort(x[:, 3 - u - v]):
                ax.add_patch(Circle((x[i, u], x[i, v]), radii[i] * 1e3, facecolor="tab:red" if magnetic[i] else "0.7",
                                    edgecolor="k", lw=0.5, alpha=0.85))
                if magnetic[i]:
                    ax.arrow(x[i, u], x[i, v], 0.8 * radii[i] * 1e3 * d[i, u], 0.8 * radii[i] * 1e3 * d[i, v],
                             width=0.15, color="k", length_includes_head=True)
            if column == 1:                              # the paths of the centres, start to end
                for i in range(n):
                    track = trajectory.positions[:, i] * 1e3
                    ax.plot(track[:, u], track[:, v], color="tab:blue", lw=0.6, alpha=0.6)
            if v == 2 and any(term.get("term") == "table" for term in trajectory.parameters.get("terms", [])):
                ax.axhline(0.0, color="tab:brown", lw=1)
            ax.set_aspect("equal")
            ax.autoscale_view()
            lo = (trajectory.positions[:, :, [u, v]] * 1e3).min(axis=(0, 1)) - 4
            hi = (trajectory.positions[:, :, [u, v]] * 1e3).max(axis=(0, 1)) + 4
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(min(lo[1], -1) if v == 2 else lo[1], hi[1])
            ax.set_title(f"{label}, t = {trajectory.time[frame] * 1e3:.1f} ms: {plane}", fontsize=9)
            ax.set_xlabel("mm")
    figure.suptitle(f"omm-magnets run spheres --config systems/examples/{name}.toml", fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--figures", action="store_true", help="run every example and draw docs/figures/spheres_*.png")
    parser.add_argument("--out", default="out/spheres_examples")
    parser.add_argument("--only", nargs="*", default=NAMES)
    args = parser.parse_args(argv)
    for make in (ring_closing, cube_knocked, chain_rotating_field, mixed_chain):
        make()
    if args.figures:
        for name in args.only:
            out = Path(args.out) / name
            subprocess.run([sys.executable, "-m", "omm_magnets.cli", "run", "spheres", "--config",
                            str(EXAMPLES / f"{name}.toml"), "--no-pictures", "--overwrite", "--out", str(out)],
                           check=True)
            draw(name, out, FIGURES / f"spheres_{name}.png")
            print(f"{name}: {FIGURES / f'spheres_{name}.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
