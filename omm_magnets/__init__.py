"""omm-magnets: assemblies of spherical permanent magnets as rigid dipolar spheres on OpenMM."""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("omm-magnets")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

from .units import SphereUnits  # noqa: E402

__all__ = ["SphereUnits", "__version__"]
