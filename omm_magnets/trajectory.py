"""Trajectory files of magnetic spheres: mdtraj-loadable HDF5 with the dipoles, spins, energies and parameters.

One file holds a whole run. It follows mdtraj's HDF5 layout (the "Pande" conventions, written with PyTables,
as mdtraj itself does), so ``mdtraj.load(path)`` opens it and sees the sphere centres as atoms: one chain, one
residue and one atom (element-less, a virtual site to mdtraj) per sphere. Because this package runs OpenMM with
**nm read as mm and ps read as ms** (see :mod:`omm_magnets.units`), the mdtraj datasets carry mdtraj's labels but
hold millimetres and milliseconds; the root attributes ``length_unit = "mm"`` and ``time_unit = "ms"`` say so.

Layout (every per-frame dataset is an extendable array whose first axis is the frame):

==========================  =================  =========  ===============================================
node                        shape              dtype      content (``units`` attribute)
==========================  =================  =========  ===============================================
``/coordinates``            (frames, n, 3)     float32    sphere centres, mm (labelled ``nanometers``)
``/time``                   (frames,)          float64    time, ms (labelled ``picoseconds``)
``/topology``               (1,)               bytes      mdtraj topology JSON
``/positions``              (frames, n, 3)     float64    sphere centres, ``meters`` (exact copy)
``/directions``             (frames, n, 3)     float64    unit dipole vectors, ``dimensionless``
``/velocities``             (frames, n, 3)     float64    centre velocities, ``meters/second`` (optional)
``/angular_velocities``     (frames, n, 3)     float64    angular velocities, ``radians/second`` (optional)
``/energies/<name>``        (frames,)          float64    energy terms, ``joules`` (optional)
``/step``                   (frames,)          int64      integrator step of each frame (optional)
==========================  =================  =========  ===============================================

Root attributes: mdtraj's ``conventions``, ``conventionVersion``, ``program``, ``programVersion``, ``title``,
``application``; and ``format`` (``"omm-magnets-trajectory"``), ``format_version``, ``length_unit``,
``time_unit``, ``parameters`` (the run's full parameters as JSON), ``scene``, ``n_spheres``, ``radius`` (m),
``remanence`` (T), ``density`` (kg/m^3), ``package_version``.

``/time`` is float64 (mdtraj writes float32 but reads any float) so that frame times stay exact over long runs.
``/velocities`` uses the unit name ``meters/second`` because mdtraj converts that node when it loads a file;
1 m/s equals 1 mm/ms, the internal velocity unit, so the label is also literally true for the relabelled units.

Frames are flushed to disk one by one: after a crash the file holds every frame written before it.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tables

from . import __version__
from .errors import InputError
from .units import OMM_LENGTH, OMM_TIME, SphereUnits

__all__ = ["MagnetTrajectory", "MagnetTrajectoryFile", "load_trajectory"]

FORMAT_NAME = "omm-magnets-trajectory"
FORMAT_VERSION = 1
#: Root attribute that keeps the run's wall-clock timing, so a summary can be rebuilt from the file alone.
TIMING_ATTRIBUTE = "run_timing"
#: Root attribute that keeps how the run ended ("complete", "interrupted at step k", ...), JSON.
STATUS_ATTRIBUTE = "run_status"

#: Per-sphere vector datasets that may be present besides the required ``directions``.
_OPTIONAL_VECTORS = ("velocities", "angular_velocities")
_VECTOR_UNITS = {
    "positions": "meters",
    "directions": "dimensionless",
    "velocities": "meters/second",
    "angular_velocities": "radians/second",
}
_MODES = ("r", "w", "a")
# mdtraj's compression (zlib level 1, byte shuffle). Off by default: with a flush after every frame, HDF5
# recompresses the partly filled chunk of every dataset each time, about 6 ms a frame against 0.3 ms uncompressed.
_ZLIB = tables.Filters(complib="zlib", shuffle=True, complevel=1)


@dataclass
class MagnetTrajectory:
    """A trajectory read into memory, SI units throughout.

    Attributes
    ----------
    time : ndarray (frames,)
        Time of each frame, s.
    positions : ndarray (frames, n, 3)
        Sphere centres, m.
    directions : ndarray (frames, n, 3)
        Unit dipole vectors.
    velocities : ndarray (frames, n, 3) or None
        Centre velocities, m/s.
    angular_velocities : ndarray (frames, n, 3) or None
        Angular velocities, rad/s.
    energies : dict of str -> ndarray (frames,)
        Energy terms, J.
    step : ndarray (frames,) of int or None
        Integrator step of each frame.
    parameters : dict
        The run's full parameters.
    radius, remanence, density : float
        Sphere radius (m), remanence (T) and density (kg/m^3).
    scene : str
        Name of the scene that produced the run ("" when unknown).
    path : str
        File the trajectory was read from.
    """

    time: np.ndarray
    positions: np.ndarray
    directions: np.ndarray
    velocities: np.ndarray | None
    angular_velocities: np.ndarray | None
    energies: dict[str, np.ndarray]
    step: np.ndarray | None
    parameters: dict
    radius: float
    remanence: float
    density: float
    scene: str = ""
    path: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_spheres(self) -> int:
        return int(self.positions.shape[1])

    @property
    def units(self) -> SphereUnits:
        """Natural units of the spheres (length a, energy B^2 a^3/mu0, time a sqrt(mu0 rho)/B)."""
        return SphereUnits(self.radius, self.remanence, self.density)

    def frame_at(self, time: float) -> int:
        """Index of the frame nearest to ``time`` (s)."""
        return int(np.argmin(np.abs(self.time - time)))


def _parameters_to_json(parameters) -> str:
    """Serialise the run's parameters; numpy scalars and arrays become plain numbers and lists."""

    def plain(value):
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, np.generic):
            return value.item()
        if isinstance(value, Path):
            return str(value)
        raise TypeError(f"parameter value {value!r} of type {type(value).__name__} is not JSON-serialisable")

    try:
        return json.dumps(parameters if parameters is not None else {}, default=plain, sort_keys=True)
    except (TypeError, ValueError) as error:
        raise InputError(f"parameters must be JSON-serialisable: {error}") from error


def _topology_json(n_spheres: int) -> bytes:
    """mdtraj's topology JSON: one chain, one residue ``MAG`` per sphere, one element-less atom ``M`` in each."""
    residues = [
        {"index": i, "name": "MAG", "resSeq": i + 1, "segmentID": "",
         "atoms": [{"index": i, "name": "M", "element": ""}]}
        for i in range(n_spheres)
    ]
    topology = {"chains": [{"index": 0, "chain_id": "A", "residues": residues}], "bonds": [], "bond_metadata": []}
    return json.dumps(topology).encode("ascii")


def _as_frames(name: str, value, n_spheres: int, per_sphere: bool) -> np.ndarray:
    """Cast one frame or a stack of frames to float64 with a leading frame axis, checking the shape."""
    array = np.asarray(value, dtype=np.float64)
    frame_shape = (n_spheres, 3) if per_sphere else ()
    if array.shape == frame_shape:
        array = array[np.newaxis]
    if array.shape[1:] != frame_shape:
        raise InputError(f"{name} must have shape {frame_shape} per frame (n_spheres = {n_spheres}), "
                         f"got {np.shape(value)}")
    return array


class MagnetTrajectoryFile:
    """Read or write a trajectory of magnetic spheres (see the module docstring for the layout).

    Parameters
    ----------
    path : str or path-like
        The ``.h5`` file.
    mode : {"r", "w", "a"}
        ``"r"`` reads an existing file; ``"w"`` creates a new file (an existing one only with ``overwrite=True``);
        ``"a"`` appends frames to an existing file, or creates it when it does not exist.
    overwrite : bool
        In mode ``"w"``, replace an existing file.
    compress : bool
        Compress new datasets with zlib (smaller files, about 20x slower frame writes).

    Notes
    -----
    HDF5 lets one process write a file, and no other open it meanwhile: read a trajectory after its run (or its
    reporter's ``close()``), not during it.

    Examples
    --------
    >>> with MagnetTrajectoryFile("run.h5", "w") as f:           # doctest: +SKIP
    ...     f.write_header(n_spheres=2, units=SphereUnits(3e-3, 1.2), parameters={"scene": "pair"})
    ...     f.write(time=0.0, positions=x, directions=u)
    >>> traj = load_trajectory("run.h5")                           # doctest: +SKIP
    """

    def __init__(self, path, mode: str = "r", overwrite: bool = False, compress: bool = False):
        self._handle = None
        self._last_rows = None               # (index, {dataset: row}) of the frame last written
        if mode not in _MODES:
            raise InputError(f"mode must be one of {_MODES}, got {mode!r}")
        self.path = os.fspath(path)
        self.mode = mode
        exists = os.path.exists(self.path)
        if mode == "r" and not exists:
            raise InputError(f"trajectory file {self.path!r} does not exist")
        if mode == "w" and exists and not overwrite:
            raise InputError(f"trajectory file {self.path!r} already exists; pass overwrite=True "
                             f"(--overwrite) to replace it, or mode='a' to append to it")
        if mode in ("w", "a") and not exists:
            parent = os.path.dirname(os.path.abspath(self.path))
            if not os.path.isdir(parent):
                raise InputError(f"directory {parent!r} of trajectory file {self.path!r} does not exist")
        try:
            if exists and mode != "w" and not tables.is_hdf5_file(self.path):
                raise InputError(f"{self.path!r} is not an HDF5 file")
            self._handle = tables.open_file(self.path, mode=mode, filters=_ZLIB if compress else None)
        except (ValueError, OSError, tables.HDF5ExtError) as error:
            # still open for writing (here or in another process), or damaged (a truncated copy)
            if isinstance(error, InputError):
                raise
            if isinstance(error, tables.HDF5ExtError) and exists:     # its own trace says nothing more
                raise InputError(f"trajectory file {self.path!r} is truncated or corrupt: HDF5 cannot read it "
                                 f"(a copy cut short, or a run killed while HDF5 wrote its metadata); run it again "
                                 f"with --overwrite") from None
            first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise InputError(f"cannot open trajectory file {self.path!r} with mode={mode!r}: {first}") from None
        self._has_header = self._format_attr() is not None
        if exists and mode != "w" and not self._has_header:
            self.close()
            raise InputError(f"{self.path!r} is not an omm-magnets trajectory (no {FORMAT_NAME!r} format attribute)")
        if self._has_header and mode == "a":
            lengths = self._frame_counts()
            if len(set(lengths.values())) > 1:       # a write cut off between datasets: keep whole frames only
                self.truncate(min(lengths.values()))

    # ------------------------------------------------------------------ context manager and lifetime
    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()

    def __del__(self):
        self.close()

    def close(self) -> None:
        """Flush and close the file (safe to call twice)."""
        if self._handle is not None and self._handle.isopen:
            self._handle.close()
        self._handle = None

    @property
    def is_open(self) -> bool:
        return self._handle is not None and self._handle.isopen

    def flush(self) -> None:
        if self.is_open:
            self._handle.flush()

    def _require_open(self):
        if not self.is_open:
            raise InputError(f"trajectory file {self.path!r} is closed")
        return self._handle

    def _require_mode(self, allowed: tuple[str, ...], action: str) -> None:
        if self.mode not in allowed:
            raise InputError(f"cannot {action} a trajectory opened with mode={self.mode!r}; "
                             f"open it with mode in {allowed}")

    # ------------------------------------------------------------------ header
    def _format_attr(self):
        attrs = self._handle.root._v_attrs
        return getattr(attrs, "format", None) if "format" in attrs._v_attrnames else None

    @property
    def has_header(self) -> bool:
        return self._has_header

    def write_header(self, n_spheres: int, units: SphereUnits, parameters: dict | None = None,
                     scene: str | None = None, title: str | None = None) -> None:
        """Write the run's description; must come before the first frame of a new file.

        Parameters
        ----------
        n_spheres : int
            Number of spheres (> 0).
        units : SphereUnits
            Radius (m), remanence (T) and density (kg/m^3) of the spheres.
        parameters : dict, optional
            The run's full parameters, JSON-serialisable (numpy values allowed).
        scene : str, optional
            Scene name; defaults to ``parameters["scene"]``.
        title : str, optional
            Free-text title (mdtraj's ``title`` attribute).
        """
        handle = self._require_open()
        self._require_mode(("w", "a"), "write to")
        if self._has_header:
            raise InputError(f"trajectory file {self.path!r} already has a header; append frames to it instead")
        if not (isinstance(n_spheres, (int, np.integer)) and n_spheres > 0):
            raise InputError(f"n_spheres must be an integer > 0, got {n_spheres!r}")
        n_spheres = int(n_spheres)
        parameters = dict(parameters or {})
        scene = str(scene if scene is not None else parameters.get("scene", ""))
        attrs = handle.root._v_attrs
        # mdtraj's conventions (mdtraj.formats.hdf5.HDF5TrajectoryFile._initialize_headers).
        attrs.conventions = "Pande"
        attrs.conventionVersion = "1.1"
        attrs.program = "omm-magnets"
        attrs.programVersion = __version__
        attrs.application = "omm-magnets"
        attrs.title = title or (f"omm-magnets {scene}" if scene else "omm-magnets")
        attrs.format = FORMAT_NAME
        attrs.format_version = np.int64(FORMAT_VERSION)
        attrs.length_unit = "mm"
        attrs.time_unit = "ms"
        attrs.length_unit_note = ("OpenMM nm are read as mm and ps as ms: /coordinates holds mm and /time ms "
                                  "under mdtraj's nanometers/picoseconds labels")
        attrs.parameters = _parameters_to_json(parameters)
        attrs.scene = scene
        attrs.n_spheres = np.int64(n_spheres)
        attrs.radius = np.float64(units.radius)
        attrs.remanence = np.float64(units.remanence)
        attrs.density = np.float64(units.density)
        attrs.package_version = __version__
        handle.create_array("/", "topology", obj=[_topology_json(n_spheres)])
        coordinates = handle.create_earray("/", "coordinates", tables.Float32Atom(), shape=(0, n_spheres, 3))
        coordinates.attrs.units = "nanometers"
        coordinates.attrs.actual_units = "millimeters"
        time = handle.create_earray("/", "time", tables.Float64Atom(), shape=(0,))
        time.attrs.units = "picoseconds"
        time.attrs.actual_units = "milliseconds"
        for name in ("positions", "directions"):
            node = handle.create_earray("/", name, tables.Float64Atom(), shape=(0, n_spheres, 3))
            node.attrs.units = _VECTOR_UNITS[name]
        self._has_header = True
        handle.flush()

    @property
    def n_spheres(self) -> int:
        self._require_header()
        return int(self._handle.root._v_attrs.n_spheres)

    @property
    def units(self) -> SphereUnits:
        self._require_header()
        attrs = self._handle.root._v_attrs
        return SphereUnits(float(attrs.radius), float(attrs.remanence), float(attrs.density))

    @property
    def parameters(self) -> dict:
        self._require_header()
        return json.loads(self._handle.root._v_attrs.parameters)

    @property
    def scene(self) -> str:
        self._require_header()
        return str(self._handle.root._v_attrs.scene)

    @property
    def run_timing(self) -> dict | None:
        """The run's wall-clock timing (``wall_seconds``, ``steps``, ``steps_per_second``), if recorded."""
        return self._read_record(TIMING_ATTRIBUTE)

    def write_run_timing(self, timing: dict) -> None:
        """Record the run's timing (JSON-serialisable dict) beside the header."""
        self._write_record(TIMING_ATTRIBUTE, timing)

    @property
    def last_time(self) -> float | None:
        """Time of the last frame, s (None when there is no frame)."""
        if not self.n_frames:
            return None
        return float(self._handle.root.time[-1]) * OMM_TIME

    @property
    def run_status(self) -> dict | None:
        """How the run ended (``status``: "complete", "stopped_early", "interrupted"; ``step``; ``message``)."""
        return self._read_record(STATUS_ATTRIBUTE)

    def write_run_status(self, status: dict) -> None:
        """Record how the run ended (JSON-serialisable dict) beside the header."""
        self._write_record(STATUS_ATTRIBUTE, status)

    def _read_record(self, attribute: str) -> dict | None:
        """The JSON record stored beside the header under ``attribute`` (timing, status), or None."""
        self._require_header()
        attrs = self._handle.root._v_attrs
        return json.loads(attrs[attribute]) if attribute in attrs._v_attrnames else None

    def _write_record(self, attribute: str, record: dict) -> None:
        self._require_header()
        self._require_mode(("w", "a"), "write to")
        self._handle.root._v_attrs[attribute] = _parameters_to_json(record)
        self._handle.flush()

    def _frame_nodes(self) -> list:
        """Every per-frame dataset of the file."""
        handle = self._handle
        nodes = [handle.get_node("/", name) for name in ("coordinates", "time", "positions", "directions")
                 + _OPTIONAL_VECTORS + ("step",) if f"/{name}" in handle]
        return nodes + [handle.get_node("/energies", name) for name in self.energy_names]

    def _frame_counts(self) -> dict:
        return {node._v_pathname: int(node.shape[0]) for node in self._frame_nodes()}

    def truncate(self, n_frames: int) -> None:
        """Keep the first ``n_frames`` frames of every dataset (a resumed run drops frames after its checkpoint)."""
        self._require_header()
        self._require_mode(("w", "a"), "truncate")
        self._last_rows = None
        if not (isinstance(n_frames, (int, np.integer)) and n_frames >= 0):
            raise InputError(f"n_frames must be an integer >= 0, got {n_frames!r}")
        for node in self._frame_nodes():
            if node.shape[0] > n_frames:
                node.truncate(int(n_frames))
        self._handle.flush()

    def frame_steps(self):
        """The step of every whole frame (an array), or None for a file written without steps."""
        handle = self._require_open()
        if not self._has_header or "/step" not in handle:
            return None
        return handle.root.step[:self.n_frames]

    def frame_digest(self, index: int) -> str:
        """SHA-256 (hex) of frame ``index`` as stored: every per-frame dataset's row, in a fixed order, names
        included; a checkpoint records the one of its last frame, so that a resume knows the file is its run's."""
        self._require_header()
        nodes = sorted(self._frame_nodes(), key=lambda node: node._v_pathname)
        written = self._last_rows
        if written is not None and written[0] == index and set(written[1]) == {n._v_pathname for n in nodes}:
            rows = written[1]                   # the frame this file just wrote: the same bytes, 0.01 ms not 1 ms
        else:
            rows = {node._v_pathname: node[int(index)] for node in nodes}
        digest = hashlib.sha256()
        for name in sorted(rows):
            row = np.ascontiguousarray(rows[name])
            digest.update(f"{name}:{row.dtype.str}:{row.shape}:".encode())
            digest.update(row.tobytes())
        return digest.hexdigest()

    @property
    def n_frames(self) -> int:
        """Frames held by every dataset (a file cut off mid-frame counts its whole frames only)."""
        if not self._has_header:
            return 0
        self._require_open()
        return min(self._frame_counts().values())

    def __len__(self) -> int:
        return self.n_frames

    @property
    def energy_names(self) -> list[str]:
        handle = self._require_open()
        if "/energies" not in handle:
            return []
        return sorted(handle.root.energies._v_children)

    def _require_header(self):
        self._require_open()
        if not self._has_header:
            raise InputError(f"trajectory file {self.path!r} has no header yet; call write_header first")

    # ------------------------------------------------------------------ writing
    def write(self, time, positions, directions, velocities=None, angular_velocities=None,
              energies: dict | None = None, step=None) -> None:
        """Append one frame, or a stack of frames (leading frame axis), and flush it to disk.

        Which optional quantities a file carries is fixed by its first frame: every later frame must carry the
        same ones (the file has no ragged arrays).

        Parameters
        ----------
        time : float or array (frames,)
            Time, s.
        positions : array (n, 3) or (frames, n, 3)
            Sphere centres, m.
        directions : array (n, 3) or (frames, n, 3)
            Unit dipole vectors.
        velocities : array, optional
            Centre velocities, m/s.
        angular_velocities : array, optional
            Angular velocities, rad/s.
        energies : dict of str -> float or array (frames,), optional
            Energy terms, J; names must be Python identifiers.
        step : int or array (frames,), optional
            Integrator step of each frame.
        """
        handle = self._require_open()
        self._require_mode(("w", "a"), "write to")
        self._require_header()
        n = self.n_spheres
        positions = _as_frames("positions", positions, n, per_sphere=True)
        n_new = positions.shape[0]
        columns = {
            "positions": positions,
            "directions": _as_frames("directions", directions, n, per_sphere=True),
            "time": _as_frames("time", time, n, per_sphere=False),
        }
        for name, value in (("velocities", velocities), ("angular_velocities", angular_velocities)):
            if value is not None:
                columns[name] = _as_frames(name, value, n, per_sphere=True)
        if step is not None:
            columns["step"] = np.asarray(step, dtype=np.int64).reshape(-1)
        energy_columns = {str(k): _as_frames(f"energies[{k!r}]", v, n, per_sphere=False)
                          for k, v in (energies or {}).items()}
        for name, array in list(columns.items()) + list(energy_columns.items()):
            if array.shape[0] != n_new:
                raise InputError(f"{name} has {array.shape[0]} frames but positions have {n_new}")
        before = int(handle.root.coordinates.shape[0])   # datasets agree: made so on open and by every write
        if before == 0:
            self._create_optional_nodes(columns, energy_columns)
        self._check_same_quantities(columns, energy_columns)

        appends = [(handle.root.coordinates, (positions / OMM_LENGTH).astype(np.float32)),
                   (handle.root.time, columns.pop("time") / OMM_TIME)]
        appends += [(handle.get_node("/", name), array) for name, array in columns.items()]
        appends += [(handle.get_node("/energies", name), array) for name, array in energy_columns.items()]
        self._last_rows = None
        try:                                   # a frame goes to every dataset or to none
            for node, array in appends:
                node.append(array)
            handle.flush()
            # the last frame's rows as stored (the atom's dtype), for frame_digest without reading them back
            self._last_rows = (before + n_new - 1, {node._v_pathname: np.asarray(array[-1], dtype=node.dtype)
                                                    for node, array in appends})
        except BaseException:
            for node, _ in appends:
                if node.shape[0] > before:
                    node.truncate(before)
            handle.flush()
            raise

    def _create_optional_nodes(self, columns: dict, energy_columns: dict) -> None:
        handle = self._handle
        for name in _OPTIONAL_VECTORS:
            if name in columns and f"/{name}" not in handle:
                node = handle.create_earray("/", name, tables.Float64Atom(), shape=(0, self.n_spheres, 3))
                node.attrs.units = _VECTOR_UNITS[name]
        if "step" in columns and "/step" not in handle:
            handle.create_earray("/", "step", tables.Int64Atom(), shape=(0,)).attrs.units = "steps"
        if energy_columns and "/energies" not in handle:
            group = handle.create_group("/", "energies", "energy terms per frame")
            group._v_attrs.units = "joules"
        for name in energy_columns:
            if not name.isidentifier():
                raise InputError(f"energy names must be Python identifiers, got {name!r}")
            if f"/energies/{name}" not in handle:
                handle.create_earray("/energies", name, tables.Float64Atom(), shape=(0,)).attrs.units = "joules"

    def _check_same_quantities(self, columns: dict, energy_columns: dict) -> None:
        handle = self._handle
        expected = {name for name in _OPTIONAL_VECTORS + ("step",) if f"/{name}" in handle}
        given = {name for name in columns if name in _OPTIONAL_VECTORS + ("step",)}
        if expected != given:
            raise InputError(f"every frame must carry the same quantities: the file has {sorted(expected)}, "
                             f"this frame has {sorted(given)}")
        if set(energy_columns) != set(self.energy_names):
            raise InputError(f"every frame must carry the same energy terms: the file has {self.energy_names}, "
                             f"this frame has {sorted(energy_columns)}")

    # ------------------------------------------------------------------ reading
    def read(self, start: int = 0, stop: int | None = None, stride: int = 1) -> MagnetTrajectory:
        """Read frames ``start:stop:stride`` into a :class:`MagnetTrajectory` (SI units)."""
        handle = self._require_open()
        self._require_mode(("r", "a"), "read")
        self._require_header()
        if not (isinstance(stride, (int, np.integer)) and stride >= 1):
            raise InputError(f"stride must be an integer >= 1, got {stride!r}")
        whole = self.n_frames                 # a file cut off mid-frame reads its whole frames only
        stop = whole if stop is None else min(stop, whole)
        frames = slice(start, stop, int(stride))

        def optional(name):
            return handle.get_node("/", name)[frames] if f"/{name}" in handle else None

        attrs = handle.root._v_attrs
        return MagnetTrajectory(
            time=handle.root.time[frames] * OMM_TIME,
            positions=handle.root.positions[frames],
            directions=handle.root.directions[frames],
            velocities=optional("velocities"),
            angular_velocities=optional("angular_velocities"),
            energies={name: handle.get_node("/energies", name)[frames] for name in self.energy_names},
            step=optional("step"),
            parameters=self.parameters,
            radius=float(attrs.radius),
            remanence=float(attrs.remanence),
            density=float(attrs.density),
            scene=str(attrs.scene),
            path=self.path,
            extra={"package_version": str(attrs.package_version), "format_version": int(attrs.format_version)},
        )


def load_trajectory(path, start: int = 0, stop: int | None = None, stride: int = 1) -> MagnetTrajectory:
    """Read a whole trajectory file (or frames ``start:stop:stride``) into memory; SI units."""
    with MagnetTrajectoryFile(path, "r") as trajectory_file:
        return trajectory_file.read(start=start, stop=stop, stride=stride)

