"""``omm-magnets reproduce``: the report's numbers are the runs' own, beside independent exact values."""
from __future__ import annotations

import json

import pytest
from PIL import Image

from omm_magnets.cli import main
from omm_magnets.errors import InputError
from omm_magnets.reproduce import reproduce
from omm_magnets.theory.ring_modes import ring_normal_modes


def test_quick_ring_and_energetics_report(tmp_path):
    sections = reproduce(tmp_path, quick=True, workers=0, sections=("energetics", "ring"), log=lambda *_: None)
    ring = next(s for s in sections if s.name == "ring")
    assert len(ring.claims) == 2
    for claim, n in zip(ring.claims, (8, 12)):
        # the quick ring (soft contact with the loaded-spacing offset, pinch 0.02) is within 0.2 % of the
        # discrete normal modes (docs/ring_dynamics.md: < 0.05 % for this stiffness; 2 periods fit to ~1e-3)
        assert float(claim.simulated) == pytest.approx(ring_normal_modes(n).Omega_N2, rel=2e-3)
    energetics = next(s for s in sections if s.name == "energetics")
    alpha = next(c for c in energetics.claims if "alpha" in c.claim)
    assert float(alpha.exact) == pytest.approx(0.294853036056694, rel=1e-10)   # docs/energetics.md (mpmath)
    report = (tmp_path / "report.md").read_text()
    assert report.count("| ring | ring N") == 2 and (tmp_path / "report.html").exists()
    # every figure the report names is a valid image; every claim row has its numbers
    for section in sections:
        for figure in section.figures:
            with Image.open(figure) as image:
                image.verify()
        for claim in section.claims:
            assert claim.paper and claim.exact and claim.verdict and "n/a" not in (claim.paper + claim.simulated)
    assert "wall time" in report
    assert (tmp_path / "ring" / "fig6_ring.png").exists()
    # the simulated number in the report is the one in the run's own summary
    summaries = [json.loads(p.read_text()) for p in (tmp_path / "ring" / "ring" / "points").glob("*/summary.json")]
    # (the report prints 6 significant digits: equal to 1e-5 relative)
    assert sorted(float(c.simulated) for c in ring.claims) == \
        pytest.approx(sorted(s["results"]["Omega_N2"] for s in summaries), rel=1e-5)


def test_unknown_section_is_refused(tmp_path, capsys):
    with pytest.raises(InputError, match="--only"):
        reproduce(tmp_path, sections=("rings",))
    with pytest.raises(SystemExit) as exit_:          # argparse refuses the choice, naming --only
        main(["reproduce", "--only", "rings", "--out", str(tmp_path)])
    assert exit_.value.code == 2 and "--only" in capsys.readouterr().err
