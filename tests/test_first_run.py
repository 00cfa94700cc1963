"""A first run without surprises: what the run commands print and write, as a new user reads it (issue 22)."""
from __future__ import annotations

import json
import math
import re

import pytest

from omm_magnets.cli import main
from omm_magnets.theory.ring_modes import ring_normal_modes


def test_ring_line_names_each_number_and_how_close_it_should_be(tmp_path, capsys):
    from omm_magnets.runs.ring import RESIDUAL_TOLERANCE
    from omm_magnets.theory.assay import amplitude_shift

    eps = 0.02
    assert main(["run", "ring", "--n", "8", "--periods", "2", "--amplitude", str(eps), "--no-pictures",
                 "--no-progress", "--out", str(tmp_path / "ring")]) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "ring" / "summary.json").read_text())
    modes_line = next(line for line in out.splitlines() if "vs the discrete normal modes" in line)
    # the line quotes the exact discrete prediction and the amplitude it was measured at
    assert f"{ring_normal_modes(8).Omega_N2:.5f}" in modes_line and f"eps = {eps:g}" in modes_line
    expected = amplitude_shift(8, eps)        # the shift measured at N = 8 (theory.assay), not N = 12's -0.24 eps^2
    assert f"expected {100 * expected:+.3f} %" in modes_line
    # and the simulation lies where the line says it should (NdFeB contact: docs/ring_dynamics.md)
    assert abs(summary["results"]["relative_difference_modes"] - expected) < RESIDUAL_TOLERANCE
    fft_line = next(line for line in out.splitlines() if "FFT peak" in line)
    resolution = 100 * summary["results"]["fft_resolution_relative"]
    assert "resolution" in fft_line and f"{resolution:.0f} % of omega" in fft_line
    # the FFT peak is off the fit by less than its resolution, as the line says
    assert abs(summary["results"]["fft_relative_difference"]) < summary["results"]["fft_resolution_relative"]
    assert "continuum 8.944" in out


def test_confinement_writes_no_carriage_return_when_stdout_is_not_a_terminal(tmp_path, capsys):
    assert main(["run", "confinement", "--n", "8", "--compression", "0.1", "--no-pictures",
                 "--out", str(tmp_path / "conf")]) == 0
    captured = capsys.readouterr()
    assert "\r" not in captured.out and "\r" not in captured.err
    assert "dL/2aN = 0.100" in captured.out


def test_ring_animation_title_names_n_once(tmp_path, monkeypatch):
    from omm_magnets.analysis import animation
    from omm_magnets.runs import ring

    titles = []
    real = animation.animate_trajectory

    def recording(trajectory, path, **options):
        titles.append(animation.frame_title(options.get("title"), trajectory.n_spheres, trajectory.time[-1]))
        return real(trajectory, path, **{**options, "max_frames": 3})

    monkeypatch.setattr(ring, "animate_trajectory", recording)
    assert main(["run", "ring", "--n", "6", "--periods", "1", "--no-progress", "--out", str(tmp_path)]) == 0
    assert titles and all(len(re.findall(r"\bN = ", t)) == 1 for t in titles), titles
    assert (tmp_path / "ring.gif").stat().st_size > 0


def test_column_growth_decides_each_length_by_its_growth_rate(tmp_path, capsys):
    # a = 2.5 mm, B = 1.195 T: G = 1.619e-4 lies between G_c(9) = 1.583e-4 and G_c(8) = 2.297e-4 (docs/buckling.md):
    # N = 9 is past threshold but grows at only ~2/s, too slowly to tip over in 1.5 s; its growth rate decides it.
    assert main(["run", "column-growth", "--radius", "2.5e-3", "--start", "8", "--max-n", "11", "--no-progress",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["exact_largest_standing_n"] == 8
    assert summary["buckled_at_n"] == 9 and summary["fell_at_n"] is None and not summary["undecided_n"]
    stages = {s["n"]: s for s in summary["history"]}
    assert stages[8]["verdict"] == "stands" and stages[8]["growth_rate_fit_per_s"] < 0
    nine = stages[9]
    # the fitted rate is the eigenvalue of linear stability (independent: generalized eigenproblem with the
    # spheres' inertia and the drag); 10 %: the fit window still carries the decaying modes (~1/s) at its start
    assert nine["growth_rate_fit_per_s"] == pytest.approx(nine["growth_rate_linear_stability_per_s"], rel=0.1)
    assert "unstable from N = 9" in out and "stands up to N = 8 (agrees)" in out
    assert "growth rate fitted" in out and "linear stability" in out


def test_growth_rate_vanishes_at_the_exact_threshold():
    # the growth-rate eigenproblem (full Hessian, inertia) and the threshold one (Schur complement, weight) are
    # different matrices: at G = G_c(N) the fastest mode neither grows nor decays (no drag)
    from omm_magnets.theory.buckling import critical_g, growth_rate

    for n in (5, 9, 14):
        g_c = critical_g(n).g_c
        assert growth_rate(n, g_c * (1 + 1e-3)) > 0
        # below it every mode oscillates: no growth without drag; with drag the slowest mode decays, at most at
        # half the drag rate (the overdamped soft mode decays slower)
        assert growth_rate(n, g_c * (1 - 1e-3)) == 0.0 and -0.2 <= growth_rate(n, g_c * (1 - 1e-3), drag=0.4) < 0
        # sigma ~ sqrt(G - G_c) near threshold: quadrupling the distance doubles the rate (to 1 %: next order)
        ratio = growth_rate(n, g_c * (1 + 4e-4)) / growth_rate(n, g_c * (1 + 1e-4))
        assert ratio == pytest.approx(2.0, rel=1e-2)
    # drag: sigma = (-gamma + sqrt(gamma^2 + 4 mu)) / 2, i.e. sigma^2 + gamma sigma is the undamped sigma^2
    n, g = 9, critical_g(9).g_c * 1.1
    free, damped = growth_rate(n, g), growth_rate(n, g, drag=0.3 * growth_rate(n, g))
    assert damped**2 + 0.3 * free * damped == pytest.approx(free**2, rel=1e-10)


def test_cylinder_run_side_view_files_and_energy_line(tmp_path, capsys):
    # one short cylinder run checks three things a newcomer stopped at: the side view, the files, the energy line
    import numpy as np
    from PIL import Image

    assert main(["run", "cylinder", "--n", "8", "--straight", "40", "--duration", "0.004",
                 "--no-progress", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    # the side view is not squashed: a 40-sphere chain beside the seed, drawn whole at equal aspect, made it a strip
    # a few pixels high
    with Image.open(tmp_path / "cylinder.png") as image:
        pixels = np.asarray(image.convert("RGB")).astype(int)
    side = pixels[:, 2 * pixels.shape[1] // 3:]
    red = (np.abs(side - [214, 39, 40]).sum(axis=-1) < 60)       # tab:red: the cylinder's spheres
    rows = np.flatnonzero(red.any(axis=1))
    # the cross-section (about 6 a tall and wide) fills a good part of the panel's height
    assert rows.size and (rows[-1] - rows[0]) > 0.3 * pixels.shape[0]
    # every file it wrote is in the README's list
    written = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file())
    assert _unlisted(written, _readme_files("cylinder")) == []
    # the energy line shows every term, so that it adds up: released (magnetic + elastic + gravitational) =
    # kinetic + dissipated, each as printed
    line = next(line for line in out.splitlines() if line.startswith("energy"))
    number = r"(-?[0-9.]+(?:e[-+]?[0-9]+)?)"
    found = re.search(rf"magnetic {number} \+ elastic {number} \+ gravitational {number} = kinetic {number} "
                      rf"\+ dissipated {number}", line)
    assert found, line
    values = [float(v) for v in found.groups()]
    # tolerance: half a unit of the last printed digit of each term (printed to 3-4 significant digits)
    slack = sum(0.5 * 10 ** (math.floor(math.log10(abs(v))) - 2) for v in values if v)
    assert abs(values[0] + values[1] + values[2] - values[3] - values[4]) <= slack, line


@pytest.mark.parametrize("scene", ["ring", "column", "column-growth", "confinement", "cylinder", "spheres"])
def test_usage_line_says_out_or_resume(scene, capsys):
    # --resume refuses --out: the usage line says they are alternatives, neither optional
    with pytest.raises(SystemExit) as exit_:
        main(["run", scene, "--help"])
    assert exit_.value.code == 0
    usage = " ".join(capsys.readouterr().out.split("options:")[0].split())
    assert "(--out DIR | --resume DIR)" in usage, usage


README_RUNS = {
    "ring": ["run", "ring", "--n", "6", "--periods", "1"],
    "column": ["run", "column", "--n", "5"],
    "column-growth": ["run", "column-growth", "--radius", "2.5e-3", "--start", "8", "--max-n", "9"],
    "confinement": ["run", "confinement", "--n", "8", "--compression", "0.1"],
}


def _readme_files(command: str) -> list:
    """The file patterns the README's 'What a run writes' table lists for ``omm-magnets run COMMAND``."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    row = next(line for line in readme.splitlines() if line.startswith(f"| `omm-magnets run {command}` |"))
    return re.findall(r"`([^`]+)`", row.split("|")[2])


def _unlisted(written, patterns) -> list:
    from fnmatch import fnmatch

    return [name for name in written if not any(fnmatch(name, pattern) for pattern in patterns)]


@pytest.mark.parametrize("command", sorted(README_RUNS))
def test_readme_lists_every_file_a_run_writes(tmp_path, command):
    out = tmp_path / "out"
    assert main([*README_RUNS[command], "--no-progress", "--out", str(out)]) == 0
    written = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert written and _unlisted(written, _readme_files(command)) == [], \
        f"README's 'What a run writes' misses files of {command}"
    # the checkpoint a dynamic run leaves (mode 600) is among them, and the README says so
    if command in ("ring", "column-growth"):
        assert any(name.endswith(".checkpoint") for name in written)
