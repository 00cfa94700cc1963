"""The scene interface (openmmtools ``TestSystem`` style): a frozen dataclass of SI parameters that builds its
system and states its own predictions.

A scene subclass defines

* ``name`` (the ``omm-magnets run NAME`` of its run script) and its parameters as dataclass fields, SI, one
  naming scheme (``radius``, ``remanence``, ``density``, ``gravity``, ``contact_stiffness``, ...), validated in
  ``__post_init__`` with :mod:`omm_magnets.validation`;
* :meth:`Scene.assembly`: the initial :class:`~omm_magnets.assembly.SphereAssembly`;
* :meth:`Scene.terms`: its force terms (:mod:`omm_magnets.terms`): the least model the scene needs;
* :meth:`Scene.theory`: the predictions that its run prints beside the measurement (the exact discrete answer
  and the paper's formula);

and inherits :meth:`Scene.build` (the :class:`~omm_magnets.engine.MagnetSystem` for given engine options) and a
lossless :meth:`Scene.to_dict` / :func:`scene_from_dict`, which ``omm-magnets analyze`` uses to rebuild the scene
from a trajectory file (``parameters["scene_parameters"]``).
"""
from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from typing import ClassVar

from omm_magnets.engine import EngineOptions, MagnetSystem, build_system
from omm_magnets.errors import InputError
from omm_magnets.jsontypes import plain
from omm_magnets.units import SphereUnits
from omm_magnets.validation import positive

#: Scene name -> class, filled as scene classes are defined.
SCENES: dict = {}
#: Key of ``MagnetSystem.parameters`` (and so of the trajectory file's parameters) holding ``to_dict()``.
PARAMETERS_KEY = "scene_parameters"


class Scene:
    """Base class of every scene; subclasses are ``@dataclass(frozen=True)``."""

    name: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("name"):
            SCENES[cls.name] = cls

    # ---- what a subclass provides -----------------------------------------------------------------------------
    def assembly(self):
        """The initial state, SI."""
        raise NotImplementedError

    def terms(self) -> list:
        """The force terms of the scene."""
        raise NotImplementedError

    def theory(self) -> dict:
        """The scene's predictions (SI and natural units), printed and stored beside the measurement."""
        return {}

    # ---- inherited ---------------------------------------------------------------------------------------------
    def _validate_material(self) -> None:
        """Check ``radius`` (m), ``remanence`` (T) and ``density`` (kg/m^3) and store them as floats."""
        for name, unit in (("radius", "m"), ("remanence", "T"), ("density", "kg/m^3")):
            object.__setattr__(self, name, positive(name, getattr(self, name), unit))

    @property
    def units(self) -> SphereUnits:
        """The material's scales (mass, natural time and force) of ``radius``, ``remanence``, ``density``."""
        return SphereUnits(self.radius, self.remanence, self.density)

    def build(self, options: EngineOptions | None = None, metadata: dict | None = None,
              assembly=None) -> MagnetSystem:
        """The :class:`MagnetSystem` of this scene, ready to simulate, for the engine ``options``.

        ``metadata`` goes to the file's parameters beside ``to_dict()``; ``assembly`` replaces the initial state
        (a later stage of a multi-stage run).
        """
        return build_system(assembly if assembly is not None else self.assembly(), self.terms(), options,
                            scene=self.name, metadata={PARAMETERS_KEY: self.to_dict(), **(metadata or {})})

    def to_dict(self) -> dict:
        """Every parameter (JSON types) and the scene's name: ``scene_from_dict(s.to_dict()) == s``."""
        values = {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        return {"scene": self.name, **values}

    @classmethod
    def from_dict(cls, data: dict):
        """The scene of ``data`` (as written by :meth:`to_dict`); an unknown key is an error naming it."""
        data = dict(data)
        data.pop("scene", None)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"{cls.name}: unknown scene parameter(s) {', '.join(unknown)} "
                             f"(known: {', '.join(sorted(known))})")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def scene_from_dict(data: dict) -> Scene:
    """Rebuild any registered scene from its :meth:`Scene.to_dict` (scene modules are imported on demand)."""
    name = data.get("scene")
    if name not in SCENES:
        import omm_magnets.systems as package
        for info in pkgutil.iter_modules(package.__path__):
            importlib.import_module(f"{package.__name__}.{info.name}")
    if name not in SCENES:
        raise InputError(f"scene: unknown scene {name!r} (known: {', '.join(sorted(SCENES))})")
    return SCENES[name].from_dict(data)


def scene_of_trajectory(parameters: dict) -> Scene:
    """The scene that wrote a trajectory file, from the file's ``parameters``."""
    if PARAMETERS_KEY not in parameters:
        raise InputError("the trajectory file records no scene parameters (written by a run of another kind, or "
                         "by an older version)")
    return scene_from_dict(parameters[PARAMETERS_KEY])
