"""The command line's shared options, each declared once: typed, range-checked, SI units."""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:                                      # pragma: no cover - Python 3.10
    import tomli as tomllib

from .checkpoint import DEFAULT_CHECKPOINT_INTERVAL, run_options_of
from .engine import DIPOLE_ENGINES, INTEGRATORS, PLATFORMS, PRECISIONS, EngineOptions
from .native.platforms import MAX_THREADS, available_cores
from .errors import InputError
from .units import DEFAULT_DENSITY
from .stability import auto_time_step
from .validation import PHYSICAL_RANGES, input_file


def bounded(kind=float, low=0.0, high=None, low_inclusive=False, unit=""):
    """An argparse type that parses ``kind`` and enforces the range (default: > 0), naming it in the error."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            value = None
            if kind is int:                  # "1e3" is an integer written as a float
                try:
                    number = float(text)
                except ValueError:
                    number = None
                if number is not None and math.isfinite(number) and number == int(number):
                    value = int(number)
            if value is None:
                noun = "an integer" if kind is int else "a number"
                raise argparse.ArgumentTypeError(f"must be {noun}, got {text!r}") from None
        ok = math.isfinite(value)
        if low is not None:
            ok = ok and (value >= low if low_inclusive else value > low)
        if high is not None:
            ok = ok and value <= high
        if not ok:
            lo = "" if low is None else f"{'>=' if low_inclusive else '>'} {low}"
            hi = "" if high is None else f"<= {high}"
            allowed = " and ".join(part for part in (lo, hi) if part) or "finite"
            raise argparse.ArgumentTypeError(f"must be {allowed}{' ' + unit if unit else ''}, got {text}")
        return value
    parse.__name__ = kind.__name__
    return parse


def physical(name: str):
    """The ``bounded`` type of a physical quantity of :data:`~omm_magnets.validation.PHYSICAL_RANGES`."""
    low, high, unit = PHYSICAL_RANGES[name]
    return bounded(float, low, high, low_inclusive=True, unit=unit)


#: Longest name of one path component when the file system does not say (255 bytes: ext4, APFS, NTFS).
NAME_MAX = 255


def path_name_limit(path: Path) -> int:
    """The longest file name (bytes) the file system holding ``path`` (or its nearest existing parent) allows."""
    probe = Path(path).absolute()
    try:
        while not os.path.isdir(probe) and probe.parent != probe:      # isdir: False (no error) for a long name
            probe = probe.parent
        return int(os.pathconf(probe, "PC_NAME_MAX"))
    except (AttributeError, OSError, ValueError):          # Windows has no pathconf
        return NAME_MAX


def output_directory(text: str) -> Path:
    """``--out``: a non-empty path (``""`` is not the working directory) whose every name the file system allows
    (a name longer than its limit, 255 bytes on most, cannot be made; found here, before any work)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a directory name, got ''")
    if "\0" in text:
        raise argparse.ArgumentTypeError("must be a directory name without NUL characters")
    path = Path(text)
    limit = path_name_limit(path)
    for part in path.parts:
        # the run writes DIR/.NAME.replaced-PID beside it (--overwrite): 24 bytes more than the name itself
        if len(os.fsencode(part)) + 24 > limit:
            raise argparse.ArgumentTypeError(f"the name {part[:20]}... is {len(os.fsencode(part))} bytes; this file "
                                             f"system allows {limit}, of which a run needs 24 for the files it puts "
                                             f"beside it: at most {limit - 24} bytes a name")
    return path


def add_sphere_arguments(parser, radius=3e-3, remanence=1.195, density=DEFAULT_DENSITY):
    ranges = {name: f"in [{low:g}, {high:g}] {unit}" for name, (low, high, unit) in PHYSICAL_RANGES.items()}
    parser.add_argument("--radius", type=physical("radius"), default=radius,
                        help=f"sphere radius, m, {ranges['radius']} (default {radius})")
    parser.add_argument("--remanence", type=physical("remanence"), default=remanence,
                        help=f"remanent field B, T, {ranges['remanence']} (default {remanence})")
    parser.add_argument("--density", type=physical("density"), default=density,
                        help=f"density, kg/m^3, {ranges['density']} (default {density})")


def time_step(low, high, unit):
    """An argparse type for ``--dt``: ``"auto"`` or a number in ``[low, high]``."""
    number = bounded(float, low, high, low_inclusive=True, unit=unit)

    def parse(text):
        return "auto" if text.strip().lower() == "auto" else number(text)
    parse.__name__ = "time step"
    return parse


def resolve_time_step(args, scene, speed=None, rule=None) -> float:
    """``args.dt`` as a number: with ``--dt auto`` the scene's rule (``rule() -> (dt, reason)``, default
    :func:`omm_magnets.stability.auto_time_step`), printed with its reason; ``args.dt`` is set to it."""
    if args.dt != "auto":
        return args.dt
    dt, reason = rule() if rule is not None else auto_time_step(scene, speed=speed)
    args.dt = dt
    run_options_of(args).announce(f"--dt auto: {dt:.4g} s: {reason}")     # once every check has passed
    return dt


def add_engine_arguments(parser, dt="auto", contact_stiffness=None, contact=True, dipole_engine=True) -> None:
    """``--dt``, ``--contact-stiffness`` (with ``contact``), ``--platform``, ``--precision``, ``--dipole-engine``."""
    low, high, unit = PHYSICAL_RANGES["dt"]
    parser.add_argument("--dt", type=time_step(low, high, unit), default=dt,
                        help=f"time step, s, in [{low:g}, {high:g}], or 'auto': the stability rule of the scene "
                             f"(omm_magnets.stability, docs/stability.md), printed with its reason (default {dt})")
    if contact:
        parser.add_argument("--contact-stiffness", type=bounded(unit="N/m^1.5"), default=contact_stiffness,
                            help="Hertz constant k of F = k delta^1.5, N/m^1.5 (default: NdFeB, about 4e9 for "
                                 "a = 3 mm)" if contact_stiffness is None else
                                 f"Hertz constant k of F = k delta^1.5, N/m^1.5 (default {contact_stiffness:g})")
    parser.add_argument("--platform", choices=PLATFORMS, default="auto",
                        help="OpenMM platform; 'auto' (default): Reference with the native kernels (they thread "
                             "themselves), CPU with the custom forces")
    parser.add_argument("--threads", type=bounded(int, 1, MAX_THREADS, low_inclusive=True), default=None,
                        help=f"threads of the native kernels (and of the CPU platform), in [1, {MAX_THREADS}] "
                             f"(default: every core, {available_cores()} here)")
    parser.add_argument("--precision", choices=PRECISIONS, default=None,
                        help="precision on platforms that offer it (CUDA, OpenCL)")
    parser.add_argument("--integrator", choices=INTEGRATORS, default="auto",
                        help="'native' (compiled one-call step, Reference/CPU), 'custom' (OpenMM CustomIntegrator, "
                             "any platform) or 'auto' (native where it runs and carries every term; default)")
    if dipole_engine:
        parser.add_argument("--dipole-engine", choices=DIPOLE_ENGINES, default="auto",
                            help="dipole and contact kernels: 'native' (compiled, CPU/Reference), 'custom' (OpenMM "
                                 "custom forces, any platform) or 'auto' (native where it builds and the platform "
                                 "allows; default)")


def add_output_arguments(parser, report_interval=True, pictures: str | None = None) -> None:
    """``--out`` (required), ``--overwrite``, ``--no-progress``; ``--report-interval``; ``--no-pictures``."""
    if report_interval:
        parser.add_argument("--report-interval", type=bounded(int, 1, low_inclusive=True), default=None,
                            help="steps between trajectory frames")
    if pictures:
        parser.add_argument("--no-pictures", action="store_true", help=f"skip {pictures}")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing run in --out (it is moved aside, and put back if the new run fails "
                             "before its first checkpoint)")
    where = parser.add_mutually_exclusive_group(required=True)      # usage: (--out DIR | --resume DIR)
    where.add_argument("--out", type=output_directory, metavar="DIR", help="output directory of a new run")
    where.add_argument("--resume", metavar="DIR", default=None,
                        help="continue the stopped run in DIR to its requested length, from its last checkpoint "
                             "(its own options are read back from DIR; give no others)")
    parser.add_argument("--checkpoint-interval", type=bounded(float, 0, low_inclusive=True, unit="s"),
                        default=DEFAULT_CHECKPOINT_INTERVAL,
                        help=f"least wall seconds between two checkpoints, taken with a frame (default "
                             f"{DEFAULT_CHECKPOINT_INTERVAL:g}; 0: one with every frame); one is also written with the "
                             f"first frame, at the end and on SIGINT/SIGTERM, so a run killed at any moment resumes")
    parser.add_argument("--force", action="store_true",
                        help="run even when the work estimate exceeds the limit (steps or projected wall time)")


#: Largest perturbation speed, m/s: a perturbation is a nudge (rolling, oscillation and falling speeds here are
#: 0.01-1 m/s; the side by side with LAMMPS perturbs by 1e-3 m/s).
MAX_PERTURBATION_SPEED = 1.0
#: Largest position jitter, in sphere radii: a jitter presses touching spheres into each other by about its size.
MAX_JITTER_RADII = 0.05


def add_perturbation_arguments(parser) -> None:
    """``--perturbation`` (m/s), ``--position-jitter`` (m) and ``--start K``: a perturbed start
    (:func:`omm_magnets.assembly.perturbed`), the same to the bit for the same K and thread count."""
    parser.add_argument("--perturbation", type=bounded(float, 0, MAX_PERTURBATION_SPEED, low_inclusive=True,
                                                       unit="m/s"), default=0.0, metavar="SPEED",
                        help="random velocity added to every free sphere at the start, standard deviation of each "
                             f"component, m/s, in [0, {MAX_PERTURBATION_SPEED:g}] (default 0: no perturbation; "
                             "benchmarks/lammps_cylinder.py uses 1e-3)")
    parser.add_argument("--position-jitter", type=bounded(float, 0, low_inclusive=True, unit="m"), default=0.0,
                        metavar="M", help="random displacement of every free sphere's centre at the start, standard "
                                          f"deviation of each component, m, at most {MAX_JITTER_RADII:g} radius "
                                          "(default 0; it presses touching spheres into each other)")
    parser.add_argument("--start", type=bounded(int, 0, low_inclusive=True), default=None, metavar="K",
                        help="number of the random stream of the perturbation, an integer >= 0 "
                             "(numpy.random.default_rng(K); default 1 when a perturbation is given)")


def perturbation_of(args, radius: float) -> dict:
    """The perturbation the parsed options ask for, checked: ``{"speed_m_s", "position_jitter_m", "start",
    "stream"}`` (``start`` None when there is none); recorded in the run's parameters."""
    from .assembly import PERTURBATION_STREAM
    speed, jitter = float(args.perturbation), float(args.position_jitter)
    start = getattr(args, "start", None)
    if not speed and not jitter:
        if start is not None:
            raise InputError("--start: the number of a random stream needs a perturbation (--perturbation SPEED "
                             "or --position-jitter M > 0)")
        return {"speed_m_s": 0.0, "position_jitter_m": 0.0, "start": None, "stream": None}
    if jitter > MAX_JITTER_RADII * radius:
        raise InputError(f"--position-jitter: must be in [0, {MAX_JITTER_RADII * radius:g}] m ({MAX_JITTER_RADII:g} "
                         f"of the radius {radius:g} m), got {jitter:g}")
    return {"speed_m_s": speed, "position_jitter_m": jitter, "start": 1 if start is None else int(start),
            "stream": PERTURBATION_STREAM}


def perturb_start(assembly, perturbation: dict, plane_normal=None):
    """``assembly`` perturbed as :func:`perturbation_of` recorded (unchanged when there is no perturbation)."""
    from .assembly import perturbed
    if perturbation["start"] is None:
        return assembly
    return perturbed(assembly, perturbation["speed_m_s"], perturbation["start"], perturbation["position_jitter_m"],
                     plane_normal)


def engine_options(args) -> EngineOptions:
    """The :class:`~omm_magnets.engine.EngineOptions` of parsed engine arguments."""
    return EngineOptions(args.platform, getattr(args, "precision", None), getattr(args, "dipole_engine", "auto"),
                         getattr(args, "threads", None), getattr(args, "integrator", "auto"))


def packaged_configs() -> list:
    """Names of the scene files shipped with the package (``omm_magnets/systems/*.toml``), for ``--config NAME``."""
    from importlib import resources
    return sorted(entry.name[:-5] for entry in resources.files("omm_magnets.systems").iterdir()
                  if entry.name.endswith(".toml"))


def config_path(text: str):
    """``--config`` FILE: the path as given when it names a file, else the packaged scene file of that name
    (``ring`` or ``ring.toml``: ``omm_magnets/systems/ring.toml``, found wherever the package is installed).
    The path as given (to be refused by :func:`load_config`, naming it) when it is neither."""
    path = Path(text)
    if os.path.exists(path) or not text.strip():      # os.path.exists: False, not an error, for a 300-byte name
        return path
    from importlib import resources
    name = path.name[:-5] if path.name.endswith(".toml") else path.name
    if name in packaged_configs() and (path.parent == Path(".") or path.parent == Path("systems")):
        return resources.files("omm_magnets.systems") / f"{name}.toml"
    return path


#: Largest scene file read (a scene file is a few lines of KEY = VALUE; 1 MiB is far beyond any).
MAX_CONFIG_BYTES = 2**20


def load_config(path) -> dict:
    """A scene file (TOML, one flat table of option names in SI) as a dict; a clear error when unreadable."""
    input_file("--config", path, max_bytes=MAX_CONFIG_BYTES, what="TOML scene file")   # not a FIFO or a device
    try:
        with open(path, "rb") as stream:
            data = tomllib.load(stream)
    except OSError as error:
        shipped = ", ".join(packaged_configs())
        raise InputError(f"--config: cannot read {path}: {error.strerror or error} (a TOML file, or the name of a "
                         f"scene file shipped with the package: {shipped})") from None
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"--config: {path} is not valid TOML ({error})") from None
    except UnicodeDecodeError as error:            # a binary file: TOML is UTF-8 text
        raise InputError(f"--config: {path} is not a UTF-8 text file (a TOML scene file of KEY = VALUE lines; "
                         f"byte {error.start} cannot be decoded)") from None
    nested = sorted(k for k, v in data.items() if isinstance(v, dict))
    if nested:
        raise InputError(f"--config: {path}: tables are not options ({', '.join(nested)}); use flat KEY = VALUE")
    # a file an option names is relative to the scene file (a scene folder moves as a whole)
    for key in FILE_OPTIONS:
        value = data.get(key)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            data[key] = str(Path(path).resolve().parent / value)
    return data


#: Options whose value is a file name: in a scene file, relative to the file.
FILE_OPTIONS = ("input", "field-csv", "field_csv")


def config_tokens(parser: argparse.ArgumentParser, config: dict, source: str = "--config") -> list:
    """Command-line tokens that set ``config``'s options on ``parser``; an unknown key is an error naming it.

    Placed before the user's own tokens, they are overridden by any option given on the command line (argparse
    keeps the last value of an option).
    """
    actions = {action.dest: action for action in parser._actions if action.option_strings}
    tokens = []
    for key, value in config.items():
        dest = key.replace("-", "_")
        action = actions.get(dest)
        skip = ("help", "config", "out", "resume")
        if action is None or dest in skip:
            known = ", ".join(sorted(d for d in actions if d not in skip))
            raise InputError(f"{source}: unknown key {key!r} (known: {known})")
        flag = action.option_strings[-1]
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            if not isinstance(value, bool):
                raise InputError(f"{source}: {key} must be true or false, got {value!r}")
            if value == isinstance(action, argparse._StoreTrueAction):
                tokens.append(flag)
        elif isinstance(value, list):
            nested = [item for item in value if isinstance(item, (list, dict))]
            # a repeatable option of several values each (--wall) takes a list of lists, one list per use
            per_use = isinstance(action, argparse._AppendAction) and isinstance(action.nargs, int)
            if nested and not (per_use and all(isinstance(item, list) and len(item) == action.nargs
                                               and not any(isinstance(x, (list, dict)) for x in item)
                                               for item in value)):
                shape = f"a list of lists of {action.nargs} numbers" if per_use else "a list of numbers or names"
                raise InputError(f"{source}: {key} must be {shape}, not of lists or tables")
            if isinstance(action, argparse._AppendAction):
                for item in value:
                    tokens += [flag, *map(_token, item)] if isinstance(item, list) else [flag, _token(item)]
            elif (action.nargs in ("*", "+") or isinstance(action.nargs, int) and action.nargs == len(value)) \
                    and (value or action.nargs == "*"):
                tokens += [flag, *map(_token, value)]
            else:
                wanted = f"{action.nargs} values" if isinstance(action.nargs, int) else "one value"
                raise InputError(f"{source}: {key} takes {wanted}, got a list of {len(value)} ({value!r}); write "
                                 f"{key} = VALUE")
        elif isinstance(value, dict):
            raise InputError(f"{source}: {key} must be a value, not a table")
        else:
            tokens += [flag, _token(value)]
    return tokens


def _token(value) -> str:
    """A TOML value as a command-line token (booleans as true/false, dates and times in ISO form)."""
    if isinstance(value, bool):
        return str(value).lower()
    return value.isoformat() if hasattr(value, "isoformat") else str(value)
