"""Time-step rules (omm_magnets.stability) against hand calculations, and each route at 0.5x and past its limit.

The routes and scenes are those of ``benchmarks/stability_map.py`` (imported from there, so the test runs what the
map measured). Measured margins (limit / rule, benchmarks/stability_map.json): ring 4.0-4.7, RATTLE 4.7-4.8, drop
3.9-4.7, two-sphere collision 2.8, sliding sphere with friction 8-15. The failure test runs each route at
``FAIL_MULTIPLE`` x its rule: at least twice its largest measured margin, so a sure failure (2x the rule would
still be stable on every route: the rule is a quarter of the linear limit).
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from omm_magnets import stability, units
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system
from omm_magnets.systems.ring import RingScene, ring_contact_force
from omm_magnets.terms import Dipoles, Gravity, HertzContact, PlanarMotion, Table, UniformField

_spec = importlib.util.spec_from_file_location(
    "stability_map", Path(__file__).resolve().parents[1] / "benchmarks" / "stability_map.py")
stability_map = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(stability_map)

A, B, RHO = 3e-3, 1.195, 7500.0
MASS = 4.0 / 3.0 * math.pi * A**3 * RHO


# ---- rules against hand calculations -------------------------------------------------------------------------------
def test_linear_stiffness_and_overlaps_by_hand():
    assert stability.linear_contact_stiffness(4e9, 1e-6) == pytest.approx(1.5 * 4e9 * 1e-3, rel=1e-14)
    assert stability.static_overlap(8.0, 1e9) == pytest.approx(4e-6, rel=1e-12)        # (8e-9)^(2/3)
    assert stability.impact_overlap(25.6, 1.0, 1.0) == pytest.approx(4.0, rel=1e-12)   # (5*25.6/4)^(2/5) = 32^0.4
    # energy balance of the impact: (1/2) m v^2 = (2/5) k delta^(5/2)
    m, k, v = 4.2e-4, 4.4e9, 0.7
    delta = stability.impact_overlap(m, k, v)
    assert 0.5 * m * v**2 == pytest.approx(0.4 * k * delta**2.5, rel=1e-12)


def test_contact_rule_by_hand():
    # k_lin = 1.5 * 4e9 * sqrt(1e-6) = 6e6 N/m, m = 6e-4 kg: sqrt(m/k_lin) = 1e-5 s
    assert stability.contact_time(6e-4, 4e9, 1e-6) == pytest.approx(1e-5, rel=1e-12)
    assert stability.contact_time_step(6e-4, 4e9, 1e-6) == pytest.approx(stability.CONTACT_FRACTION * 1e-5, rel=1e-12)
    assert stability.contact_time_step(6e-4, 4e9, 1e-6, fraction=0.5) == pytest.approx(5e-6, rel=1e-12)
    with pytest.raises(ValueError):
        stability.contact_time_step(6e-4, 4e9, 0.0)


def test_magnetic_and_field_rules_by_hand():
    mu0 = 4e-7 * math.pi                   # differs from CODATA's mu0 by 1e-10: the tolerance
    t_b = A * math.sqrt(mu0 * RHO) / B
    assert stability.magnetic_time(A, B, RHO) == pytest.approx(t_b, rel=1e-9)
    assert t_b == pytest.approx(2.437e-4, rel=1e-3)
    assert stability.constraint_time_step(A, B, RHO) == pytest.approx(stability.CONSTRAINT_FRACTION * t_b, rel=1e-9)
    moment = 4 * math.pi * A**3 * B / (3 * mu0)
    inertia = 0.4 * MASS * A**2
    assert stability.field_time_step(A, B, 0.01, RHO) == pytest.approx(
        stability.FIELD_FRACTION * math.sqrt(inertia / (moment * 0.01)), rel=1e-9)


def test_chain_load_is_the_sum_over_straddling_pairs():
    """The chain's contact load (pi/6) zeta(3) against the exact sum over the pairs straddling a bond, summed here."""
    # head-to-tail pair force at 2ak: (pi/6) k^-4 B^2 a^2/mu0; k pairs straddle a bond: (pi/6) sum k^-3
    k = np.arange(1, 2_000_001, dtype=float)
    direct = math.pi / 6 * np.sum(k**-3.0)       # the exact sum; its tail beyond K ~ 1/(2K^2): 1e-13
    assert stability.CHAIN_CONTACT_LOAD == pytest.approx(direct, rel=1e-12)
    for n in (12, 40):                            # a ring carries less than the infinite chain
        assert ring_contact_force(n) < stability.CHAIN_CONTACT_LOAD


def test_auto_time_step_of_the_ring_is_the_scene_contact_time():
    """The rule takes the chain load, the scene the ring's: k_lin ~ F^(1/3), so dt differs by (F_ring/F_chain)^(1/6)."""
    for n in (12, 40):
        scene = RingScene(n)
        dt, reason = stability.auto_time_step(scene)
        expected = 0.25 * scene.contact_time * (ring_contact_force(n) / stability.CHAIN_CONTACT_LOAD) ** (1 / 6)
        assert dt == pytest.approx(expected, rel=1e-9)
        assert reason.startswith("0.25 of sqrt(m/k_lin) of the loaded NdFeB contact")
    soft = RingScene(12, contact_stiffness=1e-3 * units.hertz_stiffness(A))
    dt_soft, reason = stability.auto_time_step(soft)
    assert "0.001 x NdFeB" in reason
    # t_c ~ k^(-1/3) at fixed load: 1e-3 x k -> 10x the step
    assert dt_soft / stability.auto_time_step(RingScene(12))[0] == pytest.approx(10.0, rel=1e-9)


def test_auto_time_step_picks_the_stiffest_limit():
    k = units.hertz_stiffness(A)
    pair = SphereAssembly(np.array([[0, 0, 0], [2.5 * A, 0, 0]]), np.array([[1.0, 0, 0]] * 2), A, B, RHO)
    msys = build_system(pair, [HertzContact(k)], EngineOptions(platform="Reference"))
    dt, reason = stability.auto_time_step(msys)
    assert "no term limits" in reason
    dt, reason = stability.auto_time_step(msys, speed=1.0)
    assert dt == pytest.approx(0.25 * stability.contact_time(MASS, k, stability.impact_overlap(MASS / 2, k, 1.0)),
                               rel=1e-12)
    assert "impact" in reason
    # constraints: the magnetic time, since the loaded contact is held
    ring = RingScene(12)
    msys = build_system(ring.assembly(), [Dipoles(), PlanarMotion()], EngineOptions(platform="Reference"))
    dt, reason = stability.auto_time_step(msys, constrained=True)
    assert dt == pytest.approx(stability.constraint_time_step(A, B, RHO), rel=1e-12)
    assert "magnetic time" in reason
    # a strong field is faster than the dipole tilt modes
    one = SphereAssembly(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), A, B, RHO)
    msys = build_system(one, [UniformField((0, 1.0, 0))], EngineOptions(platform="Reference"))
    assert stability.auto_time_step(msys)[0] == pytest.approx(stability.field_time_step(A, B, 1.0, RHO), rel=1e-12)


# ---- diagnosis of hand-made states ---------------------------------------------------------------------------------
class _State:
    """A stand-in for openmm.State: positions (mm) and velocities (mm/ms) of the 2n particles."""

    def __init__(self, x, v):
        self._x, self._v = np.asarray(x, float), np.asarray(v, float)

    def getPositions(self, asNumpy=True):
        return SimpleNamespace(_value=self._x)

    def getVelocities(self, asNumpy=True):
        return SimpleNamespace(_value=self._v)


def _pair_system():
    pair = SphereAssembly(np.array([[0, 0, 0], [2 * A, 0, 0]]), np.array([[1.0, 0, 0]] * 2), A, B, RHO)
    return build_system(pair, [Dipoles(), HertzContact(), Table(), Gravity()], EngineOptions(platform="Reference"))


def test_diagnosis_names_deep_overlap_non_finite_and_constraint():
    msys = _pair_system()
    a = units.length_to_omm(A)
    dirs = [[1, 0, 0], [1, 0, 0]]
    fine = _State([[0, 0, a], [2 * a, 0, a]] + dirs, np.zeros((4, 3)))
    assert stability.diagnose_divergence(msys, fine).startswith("no divergence detected")
    deep = _State([[0, 0, a], [1.5 * a, 0, a]] + dirs, np.zeros((4, 3)))
    text = stability.diagnose_divergence(msys, deep)
    assert "contact overlap: spheres 0 and 1 overlap by 0.5 a" in text and "--dt" in text \
        and "--contact-stiffness" in text
    sunk = _State([[0, 0, 0.5 * a], [2 * a, 0, a]] + dirs, np.zeros((4, 3)))
    assert "table overlap: sphere 0" in stability.diagnose_divergence(msys, sunk)
    nan = _State([[0, 0, a], [2 * a, 0, np.nan]] + dirs, np.zeros((4, 3)))
    assert "non-finite" in stability.diagnose_divergence(msys, nan)
    off = _State([[0, 0, a], [2.1 * a, 0, a]] + dirs, np.zeros((4, 3)))
    text = stability.diagnose_divergence(msys, off, distance_constraints=[(0, 1, 2 * a)])
    assert "distance constraint cannot be satisfied" in text


def test_each_cause_is_named_by_its_own_check():
    """One check per cause: a state with one fault fires exactly the check of that fault, a healthy one none."""
    from omm_magnets.stability import diagnosis
    msys = _pair_system()
    a = units.length_to_omm(A)
    dirs = [[1, 0, 0], [1, 0, 0]]
    cases = {None: ([[0, 0, a], [2 * a, 0, a]], ()),
             "contact_overlap": ([[0, 0, a], [1.5 * a, 0, a]], ()),
             "table_overlap": ([[0, 0, 0.5 * a], [2 * a, 0, a]], ()),
             "non_finite": ([[0, 0, a], [2 * a, 0, np.nan]], ()),
             "constraint_not_held": ([[0, 0, a], [2.1 * a, 0, a]], [(0, 1, 2 * a)])}
    for cause, (centres, constraints) in cases.items():
        evidence = diagnosis.gather_evidence(msys, _State(centres + dirs, np.zeros((4, 3))),
                                             distance_constraints=constraints)
        fired = [check.__name__ for check in diagnosis.CHECKS if check(evidence)]
        assert fired == ([cause] if cause else []), (cause, fired)


def test_diagnosis_names_a_friction_slip_that_flips():
    from omm_magnets.terms import TableFriction
    one = SphereAssembly(np.array([[0, 0, A]]), np.array([[1.0, 0, 0]]), A, B, RHO)
    msys = build_system(one, [Gravity(), Table(), TableFriction(0.5)], EngineOptions(platform="Reference"))
    a = units.length_to_omm(A)
    x = [[0, 0, 0.999 * a], [1, 0, 0]]
    before = _State(x, [[0.1, 0, 0], [0, 0, 0]])
    after = _State(x, [[-0.1, 0, 0], [0, 0, 0]])
    text = stability.diagnose_divergence(msys, after, previous_state=before)
    assert "table friction: the slip of sphere(s) [0] flipped sign" in text


# ---- routes at 0.5x the rule and past the limit --------------------------------------------------------------------
def _ring(n, f):
    return stability_map.ring_system(n, f)


#: route id -> (builder of (msys, constraints, duration, rule, reason), speed for the rule, energy bound at 0.5x,
#: failure multiple of the rule, causes the diagnosis may name first). Energy bounds: |E - E0| / scale at 0.5x the
#: rule; the ring's vibration holds ~1e-4 of the energy scale and a second-order step errs on it by (omega dt)^2 ~ 1e-2,
#: so 1e-6 is generous (measured 3e-12 NdFeB, 3e-10 at 1e-3, 3e-9 RATTLE); an impact at 0.5x the rule is resolved
#: by ~40 steps and errs by (omega dt)^2 / 4 ~ 1 % of the kinetic energy during contact (measured 0.1-0.3 %): 1e-2.
CONTACT_CAUSES = ("energy", "contact overlap", "non-finite")
ROUTES = {
    "ring12-ndfeb": (lambda: _ring(12, 1.0), None, 1e-6, 10, CONTACT_CAUSES),
    "ring12-soft1e-3": (lambda: _ring(12, 1e-3), None, 1e-6, 10, CONTACT_CAUSES),
    "ring12-soft1e-4": (lambda: _ring(12, 1e-4), None, 1e-6, 10, CONTACT_CAUSES),
    "rattle12": (lambda: stability_map.ring_system(12, 1.0, rattle=True), None, 1e-6, 10,
                 ("energy", "constraint", "non-finite")),
    "drop-1m/s": (lambda: stability_map.drop_system(1.0, 1.0), 1.0, 1e-2, 10, ("energy", "table overlap", "non-finite")),
    "collision-1m/s": (lambda: stability_map.collision_system(1.0, 1.0), 1.0, 1e-2, 6, CONTACT_CAUSES),
    "collision-soft-0.3m/s": (lambda: stability_map.collision_system(1e-3, 0.3), 0.3, 1e-2, 6, CONTACT_CAUSES),
    "friction-mu0.5": (lambda: stability_map.friction_system(1.0, 0.5), None, None, 30,
                       ("energy", "table overlap", "non-finite")),
}
SLOW = {
    "ring40-ndfeb": (lambda: _ring(40, 1.0), None, 1e-6, 10, CONTACT_CAUSES),
    "ring40-soft1e-2": (lambda: _ring(40, 1e-2), None, 1e-6, 10, CONTACT_CAUSES),
    "rattle40": (lambda: stability_map.ring_system(40, 1.0, rattle=True), None, 1e-6, 10,
                 ("energy", "constraint", "non-finite")),
    "ring12-custom-integrator": (lambda: stability_map.ring_system(12, 1e-3, integrator="custom"), None, 1e-6, 10,
                                 CONTACT_CAUSES),
    "friction-soft-mu1": (lambda: stability_map.friction_system(1e-2, 1.0), None, None, 30,
                          ("energy", "table overlap", "non-finite")),
}
PARAMS = [pytest.param(k, id=k) for k in ROUTES] + [pytest.param(k, id=k, marks=pytest.mark.slow) for k in SLOW]


def _route(name):
    return {**ROUTES, **SLOW}[name]


@pytest.mark.parametrize("name", PARAMS)
def test_half_the_rule_is_stable_and_accurate(name):
    build, speed, bound, _, _ = _route(name)
    msys, constraints, duration, rule, _ = build()
    trial = stability.run_trial(msys, 0.5 * rule, duration, distance_constraints=constraints, speed=speed)
    assert trial.stable, trial.diagnosis
    if bound is not None:
        assert trial.max_deviation < bound
    else:
        # the sliding sphere: friction only takes energy out, and it ends rolling at 5/7 of its speed exactly
        # (the stick-slip impulse is exact; 1e-9 in tests/test_native_integrator.py, 1e-6 here after the longer run)
        assert trial.max_rise <= 1e-9
        context = stability.trial_context(msys, 0.5 * rule)
        context.getIntegrator().step(int(math.ceil(duration / (0.5 * rule))))
        v = context.getState(getVelocities=True).getVelocities(asNumpy=True)._value[0]
        assert v[0] * units.OMM_VELOCITY == pytest.approx(5 / 7 * 1.0, rel=1e-6)


@pytest.mark.parametrize("name", PARAMS)
def test_past_the_limit_it_diverges_and_says_why(name):
    build, speed, _, multiple, causes = _route(name)
    msys, constraints, duration, rule, _ = build()
    trial = stability.run_trial(msys, multiple * rule, duration, distance_constraints=constraints, speed=speed)
    assert not trial.stable
    text = trial.diagnosis
    assert text.startswith("diverged: ")
    first = text[len("diverged: "):]
    assert first.startswith(causes), text
    assert "--dt" in text and f"{multiple * rule:.3g} s now" in text


def test_rattle_run_on_past_the_energy_check_names_the_constraint():
    """With the energy check off, the constrained ring at 10x its rule (2x its measured limit) breaks SHAKE."""
    msys, constraints, duration, rule, _ = stability_map.ring_system(12, 1.0, rattle=True)
    trial = stability.run_trial(msys, 10 * rule, 10 * duration, distance_constraints=constraints, bound=math.inf)
    assert not trial.stable
    assert trial.diagnosis.startswith("diverged: a distance constraint cannot be satisfied"), trial.diagnosis


def test_quoted_margins_are_those_the_map_measured():
    """MEASURED_MARGINS (quoted in every reason) against benchmarks/stability_map.json, to the map's 3 % bisection."""
    import json
    data = json.loads((Path(__file__).resolve().parents[1] / "benchmarks" / "stability_map.json").read_text())
    kinds = {"loaded contact": ("ring N=",), "impact": ("collision",), "table": ("drop", "friction", "cylinder"),
             "magnetic": ("rattle",)}
    for kind, prefixes in kinds.items():
        margins = [r["margin"] for r in data["records"] if r["route"].startswith(prefixes)
                   and not (r["route"].startswith("friction") and r["args"][1] > 0.1)]  # short runs at mu >= 0.5
        low, high = stability.MEASURED_MARGINS[kind]
        assert min(margins) == pytest.approx(low, rel=0.03), kind
        assert max(margins) == pytest.approx(high, rel=0.03), kind
    # ... and the map's numbers are what a bisection measures now, not only what it once wrote: the cheap routes
    # (a head-on collision, a drop on the table; 0.1 s of CPU each) measured again here, to the 3 % bisection
    for label, builder, args in (("collision v=1.0", stability_map.collision_system, (1.0, 1.0)),
                                 ("drop v=1.0", stability_map.drop_system, (1.0, 1.0))):
        recorded = next(r for r in data["records"] if r["route"] == label and r["args"] == list(args))
        again = stability_map.measure(label, builder, *args, speed=args[1])
        assert again["margin"] == pytest.approx(recorded["margin"], rel=0.03), label
