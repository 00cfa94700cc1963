"""Walk one build from scene to running simulation and count its returns to a higher floor (docs/architecture.md).

Traces every call into a module of ours (the foundation's helpers left out: every floor calls them) while
``RingScene(n=12).build(EngineOptions(platform="CPU"))`` and ``create_simulation(msys, dt)`` run, floors as
``LAYERS`` of tests/test_architecture.py. A stop is a module entered; a *return* is a stop on a higher floor than
the one before it, followed later by a descent again. ``passes`` folds a loop over the terms (engine -> terms ->
engine -> terms ...) into one visit. The last line splits the returns at ``engine: build_system``: the scene's
own (its assembly from geometry and theory, its term objects) and those of the build. Usage: ``python benchmarks/build_walk.py``.
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_architecture import LAYER_OF, LAYERS  # noqa: E402

import omm_magnets.native as native  # noqa: E402
from omm_magnets.engine import EngineOptions, create_simulation  # noqa: E402
from omm_magnets.systems.ring import RingScene  # noqa: E402


def walk():
    native.native_available()                        # build and load the plugin before the walk
    scene = RingScene(n=12)
    dt = scene.suggested_dt()
    options = EngineOptions(platform="CPU")            # the walk's input, like the scene: made before the trace
    foundation = set(LAYERS[0][1])
    stops = []

    def tracer(frame, event, arg):
        module = frame.f_globals.get("__name__", "")
        if event == "call" and module in LAYER_OF and module not in foundation:
            if not stops or stops[-1][0] != module:
                stops.append((module, frame.f_code.co_name))
    previous = sys.gettrace()                          # a coverage tracer, under the test suite: put back after
    sys.settrace(tracer)
    try:
        msys = scene.build(options)
        create_simulation(msys, dt)
    finally:
        sys.settrace(previous)
    return stops, msys


def fold_loops(stops):
    """Fold a repeated pair of stops (a loop over the terms) into one visit."""
    out = []
    for stop in stops:
        out.append(stop)
        while len(out) >= 4 and [m for m, _ in out[-2:]] == [m for m, _ in out[-4:-2]]:
            del out[-2:]
    return out


def returns(stops, start=0):
    """Returns to a higher floor among ``stops[start:]`` (``start``: the index of the first stop counted)."""
    floors = [LAYER_OF[m] for m, _ in stops]
    return sum(1 for k in range(max(start, 1), len(floors))
               if floors[k] > floors[k - 1] and min(floors[k:]) < floors[k])


def first_build_stop(stops):
    """Index of the ``engine: build_system`` stop: what comes before it is the scene's own work."""
    return next(k for k, (m, f) in enumerate(stops) if m == "omm_magnets.engine" and f == "build_system")


if __name__ == "__main__":
    stops, msys = walk()
    passes = fold_loops(stops)
    for k, (module, function) in enumerate(passes):
        print(f"{k + 1:2d} {module:32s} {LAYERS[LAYER_OF[module]][0]:10s} {function}")
    build = first_build_stop(passes)
    print(f"integrator {msys.integrator}; calls: {len(stops)} stops, {returns(stops)} returns; loops folded: "
          f"{len(passes)} stops in {len({m for m, _ in passes})} modules, {returns(passes)} returns "
          f"({returns(passes) - returns(passes, build)} in the scene, {returns(passes, build)} from build_system "
          f"to the running simulation)")
