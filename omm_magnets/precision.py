"""Which floating-point precision each scene needs on the GPU platforms (CUDA, OpenCL).

OpenMM's CUDA and OpenCL platforms offer three precisions (``Precision`` property):

* ``single``: positions, forces and the integrator's arithmetic in float32;
* ``mixed``: forces from float32 positions, but the integrator (positions, velocities, the per-DOF steps of the
  ``CustomIntegrator``) in float64;
* ``double``: everything in float64.

On OpenCL (measured, POCL) forces are summed in 64-bit fixed point with 2^-32 resolution whatever the precision:
an 8 mN weight comes back to 3e-8, double included, so "double" there is double up to 2.3e-10 N absolute (the
package's internal force unit is the newton).
Reference is double only; CPU has a fixed precision of its own and takes no ``Precision`` property.

What limits this package in float32 (measured on OpenCL, POCL, ``benchmarks/opencl_precision.py``, docs/gpu.md):

* The Hertz overlap of loaded NdFeB contacts is about 2e-4 of the diameter (1.2e-3 mm for a = 3 mm), while float32
  resolves a coordinate of 12 mm to 1e-6 mm: the contact force of such a contact is off by 2.5e-4 at the origin,
  3e-3 at 60 mm and 2.6 % at 0.9 m (single and mixed alike: both evaluate forces from float32 positions).
* In single precision the position update ``x + v dt`` is rounded to the float32 spacing of ``x`` at every step;
  with the small steps that stiff contacts need, ``v dt`` is only 80 to 700 spacings (ring, N = 20 to 8), so the
  motion itself is rounded. The ring's frequency error against the Reference run grows with N: 7e-7 (N = 8),
  4e-6 (12), 2e-5 (20), 1.2e-4 (40: 60 % of the scene's 2e-4 accuracy), its energy drift 1e-6 to 3e-5; mixed
  precision (double integration) stays at 2e-7 to 3e-6 with the same float32 forces. So it is the integration,
  not the force, that single precision cannot hold.

Policy (:data:`SCENE_PRECISION`): every scene whose results rest on stiff Hertz contacts refuses single precision
and defaults to mixed, the cheapest precision measured to keep the ring's accuracy (on GPUs mixed costs about what
single does; float64 runs at 1/2 to 1/64 of the float32 rate, depending on the card). Scenes without a stated
accuracy (``spheres``, ``custom``, ``None``) default to mixed and accept any precision. CPU and Reference have no
choice: ``None``.
"""
from __future__ import annotations

from dataclasses import dataclass

from .errors import InputError

PRECISIONS = ("single", "mixed", "double")
#: Platforms with a ``Precision`` property.
GPU_PLATFORMS = ("CUDA", "OpenCL")
#: Cost order on GPU platforms, cheapest first (mixed is close to single; double is far slower on most GPUs).
COST_ORDER = PRECISIONS


@dataclass(frozen=True)
class ScenePrecision:
    """A scene's accuracy claim and the precisions that hold it on GPU platforms."""

    accuracy: str
    allowed: tuple
    evidence: str
    #: The precision used when none is asked for; None: the cheapest allowed one.
    preferred: str | None = None

    def __post_init__(self):
        if not self.allowed or any(p not in PRECISIONS for p in self.allowed):
            raise ValueError(f"allowed must be a non-empty subset of {PRECISIONS}, got {self.allowed!r}")
        if self.preferred is not None and self.preferred not in self.allowed:
            raise ValueError(f"preferred {self.preferred!r} is not among the allowed {self.allowed!r}")

    @property
    def default(self) -> str:
        """``preferred``, else the cheapest allowed precision."""
        return self.preferred or next(p for p in COST_ORDER if p in self.allowed)


_CONTACT_REASON = ("single precision rounds every position update x + v dt to float32, which the small time steps "
                   "of stiff Hertz contacts cannot afford")

#: Per scene name (the ``scene`` of :func:`omm_magnets.engine.build_system`, ``MagnetSystem.parameters``).
SCENE_PRECISION = {
    "ring": ScenePrecision(
        accuracy="Omega N^2 within 0.02 % of the discrete ring's normal modes (docs/ring_dynamics.md)",
        allowed=("mixed", "double"),
        evidence="measured on OpenCL (POCL), NdFeB contacts, eps = 0.02: relative difference of Omega N^2 from the "
                 "Reference run single 7e-7 / 4e-6 / 2e-5 / 1.2e-4 at N = 8 / 12 / 20 / 40 (about N^3), mixed 2e-7 "
                 "to 3e-6, double 1e-8; " + _CONTACT_REASON),
    "column": ScenePrecision(
        accuracy="stands or buckles as the exact linear-stability threshold says (docs/buckling.md)",
        allowed=("mixed", "double"),
        evidence="not measured on a GPU platform; its loaded contacts sit up to 2aN above the table, where float32 "
                 "resolves the Hertz overlap less well than in the ring (force error ~ 1e-6 mm per 12 mm of "
                 "height over a 1.2e-3 mm overlap); " + _CONTACT_REASON),
    "column-growth": ScenePrecision(
        accuracy="the sphere count at which the growing column buckles (docs/buckling.md)",
        allowed=("mixed", "double"),
        evidence="not measured on a GPU platform; the same loaded contacts as the column, plus collisions; "
                 + _CONTACT_REASON),
}
#: Scenes with no stated accuracy (the user's own arrangement): any precision, mixed by default.
OPEN_SCENE = ScenePrecision(accuracy="none stated (the user's own arrangement)", allowed=PRECISIONS,
                            evidence="any precision may be asked for; the default is mixed, the cheapest precision "
                                     "measured to keep a contact scene's accuracy (single would be cheaper, but most "
                                     "arrangements have stiff contacts)", preferred="mixed")


def _scene_name(scene) -> str | None:
    """A scene name from a name, a ``MagnetSystem`` (its ``parameters["scene"]``) or a scene object (its ``name``)."""
    if scene is None or isinstance(scene, str):
        return scene
    parameters = getattr(scene, "parameters", None)
    if isinstance(parameters, dict):
        return parameters.get("scene")
    name = getattr(scene, "name", None)
    if isinstance(name, str):
        return name
    raise InputError(f"scene must be a scene name (one of {', '.join(SCENE_PRECISION)}, or any other name for a "
                     f"scene without a stated accuracy), a MagnetSystem or a scene, got {scene!r}")


def scene_precision(scene=None) -> ScenePrecision:
    """The :class:`ScenePrecision` of ``scene`` (a name, MagnetSystem or scene; others get :data:`OPEN_SCENE`)."""
    return SCENE_PRECISION.get(_scene_name(scene), OPEN_SCENE)


def default_precision(platform: str, scene=None) -> str | None:
    """The cheapest precision that keeps ``scene``'s stated accuracy on ``platform``.

    ``"mixed"`` or another entry of :data:`PRECISIONS` on CUDA and OpenCL; ``None`` on CPU and Reference, which take
    no precision (Reference is double, CPU has its own fixed precision).
    """
    if platform not in GPU_PLATFORMS:
        return None
    return scene_precision(scene).default


def check_precision(platform: str, precision: str | None, scene=None) -> str | None:
    """Validate ``precision`` for ``scene`` on ``platform``; return the precision to use.

    ``None`` means :func:`default_precision`. Raises :class:`~omm_magnets.errors.InputError` naming ``precision``
    and the allowed values when the value is not a precision, when Reference is asked for less than double, and on
    CUDA/OpenCL when the scene's stated accuracy needs more than ``precision`` (single for the contact scenes).
    ``scene``: a scene name, a ``MagnetSystem`` or a scene object (``RingScene(...)``).
    On CPU the value is checked and returned, but the platform has no precision property to set.
    """
    if precision is not None and precision not in PRECISIONS:
        raise InputError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if platform == "Reference":
        if precision not in (None, "double"):
            raise InputError(f"precision must be double on the Reference platform (allowed: double), "
                             f"got {precision!r}")
        return precision
    if platform not in GPU_PLATFORMS:
        return precision
    rule = scene_precision(scene)
    if precision is None:
        return rule.default
    if precision not in rule.allowed:
        name = _scene_name(scene)
        raise InputError(f"precision {precision!r} cannot hold the accuracy of the {name} scene on {platform} "
                         f"({rule.accuracy}); allowed: {', '.join(rule.allowed)} (default {rule.default}). "
                         f"Why: {rule.evidence}")
    return precision


__all__ = ["PRECISIONS", "GPU_PLATFORMS", "ScenePrecision", "SCENE_PRECISION", "OPEN_SCENE", "scene_precision",
           "default_precision", "check_precision"]
