"""The README tells what happens (issue 27, deliverable 7): every command and Python block in it runs, twice in the
same folder (a user who runs it again gets the same, not an error that the files exist).

The default run appends options that shorten the long commands (fewer steps, no pictures, one local process for
the sweep; the option lists below say which); ``-m slow`` runs every snippet exactly as written. A snippet that
is neither run here nor listed as skipped (with the reason) fails the test, so a new README command is covered.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cli_runner import run_cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: Options appended (argparse keeps the last value) to make a command cheap in the default run, by its first words.
CHEAP = {
    ("run", "ring"): ["--periods", "1", "--no-pictures", "--no-progress"],
    ("run", "column"): ["--no-pictures", "--no-progress"],
    ("run", "column-growth"): ["--start", "4", "--max-n", "5", "--time-per-sphere", "0.02", "--no-pictures",
                               "--no-progress"],
    ("run", "spheres"): ["--duration", "2e-4", "--no-pictures", "--no-progress"],
    ("run", "cylinder"): ["--duration", "0.005", "--no-pictures", "--no-progress"],
    ("run", "confinement"): ["--n", "12", "--no-pictures", "--no-progress"],
    ("sweep",): ["--set", "no_pictures=true", "--workers", "0", "--no-progress"],
    ("bench",): ["--steps", "50", "--warmup", "0", "--repeats", "1"],
    ("reproduce",): ["--only", "energetics", "--workers", "0"],
    ("stiffness",): ["--n-max", "40"],
    ("ensemble",): ["--starts", "2", "--set", "duration=0.005", "--set", "no_pictures=true", "--workers", "0",
                    "--no-progress"],
}
#: Snippets that are not omm-magnets commands, and why they are not run here.
NOT_RUN = {
    "python -m venv": "makes the test environment itself (CI runs it)",
    "python -m pip install": "installs the package these tests import (the part after && is run)",
    "python -m pytest": "runs these tests",
    "python benchmarks/": "a benchmark of minutes beside LAMMPS (benchmarks/ keeps its results)",
    "python -m omm_magnets.analysis.report": "rewrites the README from a report (tests/test_reproduce.py checks it)",
    "time omm-magnets": "the timed runs of the report section (minutes); the same commands run without time",
}
#: The spheres the README's ``--input my.csv`` reads (two touching spheres, head to tail, resting on the table z = 0).
MY_CSV = "x,y,z,mx,my,mz\n0,0,0.003,1,0,0\n0.006,0,0.003,1,0,0\n"


def snippets():
    """``("shell", command)`` for every command line of the README's indented code blocks, ``("python", code)``
    for every fenced Python block, in the README's order."""
    text = README.read_text()
    found = []
    for block in re.findall(r"```python\n(.*?)```", text, flags=re.S):
        found.append(("python", block))
    lines = text.splitlines()
    for number, line in enumerate(lines):
        if not line.startswith("    ") or line.startswith("     "):
            continue
        command = line.strip()
        while command.endswith("\\") and number + 1 < len(lines):   # a command continued on the next line
            number += 1
            command = command[:-1] + " " + lines[number].strip()
        if not command.startswith(("omm-magnets", "python ", "time ")):
            continue
        found.append(("shell", command))
    return found


def command_words(command: str):
    """The argv of an ``omm-magnets`` command line (its comment and any ``install && `` before it removed), or
    None with the reason it is not run."""
    command = re.sub(r"\s+#\s.*$", "", command).strip()
    for prefix, reason in NOT_RUN.items():
        if command.startswith(prefix):
            if "&& omm-magnets" in command:
                command = command.split("&&", 1)[1].strip()
                break
            return None, reason
    words = command.split()
    assert words[0] == "omm-magnets", command
    return words[1:], None


def cheap(argv):
    for words, extra in CHEAP.items():
        if tuple(argv[:len(words)]) == words:
            return argv + extra
    return argv


def run_all(folder: Path, exact: bool) -> list:
    """Run every snippet in ``folder``; the failures."""
    (folder / "my.csv").write_text(MY_CSV)
    # the commands that name a file of the checkout (a worked example's scene file, a tracked ring) are written to
    # run from the repository's root, as a user who cloned it runs them
    for name in ("docs", "systems"):
        if not (folder / name).exists():
            (folder / name).symlink_to(ROOT / name, target_is_directory=True)
    failures = []
    old = os.getcwd()
    os.chdir(folder)
    try:
        for kind, snippet in snippets():
            if kind == "python":
                code = snippet if exact else snippet.replace("integrate(simulation, 1000,", "integrate(simulation, 100,")
                result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
                if result.returncode != 0:
                    failures.append(f"python block -> {result.returncode}: {result.stderr[-800:]}")
                continue
            argv, reason = command_words(snippet)
            if argv is None:
                continue
            argv = argv if exact else cheap(argv)
            status, out, err = run_cli(argv)
            if status != 0:
                failures.append(f"{' '.join(argv)} -> {status}: {err.strip()[-600:]}")
    finally:
        os.chdir(old)
    return failures


def test_every_snippet_is_run_or_skipped_with_a_reason():
    kinds = [kind for kind, _ in snippets()]
    assert kinds.count("python") >= 2
    for kind, snippet in snippets():
        if kind == "shell":
            argv, reason = command_words(snippet)
            assert argv is not None or reason, snippet
    commands = [command_words(s)[0] for k, s in snippets() if k == "shell"]
    assert sum(argv is not None for argv in commands) >= 15


def test_readme_snippets_run_twice_in_one_folder(tmp_path):
    """Each command and block, cheapened, runs to exit 0; then all of them again in the same folder."""
    first = run_all(tmp_path, exact=False)
    assert first == [], "\n".join(first)
    second = run_all(tmp_path, exact=False)
    assert second == [], "second run in the same folder:\n" + "\n".join(second)
    listed = {p.name for p in tmp_path.iterdir()}
    assert {"ring.h5", "ring.checkpoint", "out", "my.csv"} <= listed, listed


@pytest.mark.slow
def test_readme_snippets_as_written_run_twice(tmp_path):
    for attempt in ("first", "second"):
        failures = run_all(tmp_path, exact=True)
        assert failures == [], f"{attempt} run:\n" + "\n".join(failures)


def test_the_package_ships_its_docs_pages_and_scene_files(tmp_path):
    """What ``pip install .`` installs (setuptools' build_py of pyproject's configuration): the docs pages the
    report links to (omm_magnets/docs/*.md, copied into a report's docs/) and the scene files --config NAME finds."""
    build = tmp_path / "build"
    code = (f"import sys, setuptools; sys.argv = ['setup.py', '-q', 'build_py', '-d', {str(build)!r}]; "
            f"setuptools.setup()")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    pages = {p.name for p in (build / "omm_magnets" / "docs").glob("*.md")}
    assert {p.name for p in (ROOT / "docs").glob("*.md")} <= pages
    assert {"ring.toml", "cylinder.toml"} <= {p.name for p in (build / "omm_magnets" / "systems").glob("*.toml")}
