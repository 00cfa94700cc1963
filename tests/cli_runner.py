"""The command line run in this process, as the tests call it: ``main(argv)`` with its output captured."""
from __future__ import annotations

import contextlib
import io
import os

from omm_magnets.cli import main


def run_cli(argv, cwd=None, validate_only=False):
    """``main(argv)`` in this process, in ``cwd`` if given: (exit status, stdout, stderr); argparse's exit (a
    refusal, --help) is returned as its status."""
    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                status = main(list(argv), validate_only=validate_only)
            except SystemExit as exit_:
                status = exit_.code
    finally:
        os.chdir(old)
    return status, out.getvalue(), err.getvalue()
