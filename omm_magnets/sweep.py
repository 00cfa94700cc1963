"""Parameter sweeps: the cartesian product of a scene's options, each point one ordinary ``omm-magnets run``.

A point is the argument list of ``omm-magnets run SCENE`` (the fixed ``--set`` options plus one value of every
``--param``) run in its own directory ``DIR/points/<key>``, where ``key`` hashes the scene, the options and the
package version. A point whose ``point.json`` records that key and whose ``summary.json`` exists is finished and
skipped; a failed point is retried once, then reported with its error while the sweep goes on. Summaries are
written atomically by the run scripts, so a killed worker loses at most its own point. Every finished point's
summary is flattened into one row of ``DIR/sweep.csv`` (and ``DIR/sweep.parquet`` where pyarrow is installed).

Points fan out over ``dask.distributed`` (the optional ``sweep`` extra): an embedded ``LocalCluster`` of
``workers`` single-threaded processes by default, or a running scheduler at ``scheduler`` (``tcp://host:port``)
with nothing else changed. Without Dask, or with ``workers=0``, the points run one after another in this process.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import itertools
import json
import logging
import math
import os
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import __version__
from .errors import InputError
from .native.platforms import THREADS_VARIABLE, available_cores
from .runs import scene_modules, scene_parser
from .simulation import writable_directory, write_json

#: Retries of a failed point before it is reported as failed.
RETRIES = 1
#: Most points a sweep runs without ``--force``: each point is one run, and every point is validated through its
#: scene (built, not run) before the first one starts, which takes 0.1-1 s a point.
MAX_POINTS = 1000
#: Most points even with ``--force``: every point is validated (0.1-1 s each) and kept in memory before any runs.
FORCED_MAX_POINTS = 10**6
#: Options a sweep sets itself for every point (its directory, no progress bar, replace a failed attempt).
SWEEP_OWNED = {"out": "DIR/points/KEY", "resume": "none", "overwrite": "on", "no_progress": "on", "config": "none",
               "help": "none"}
#: Seconds to wait for a Dask scheduler given by address before saying it cannot be reached (a reachable one
#: answers in well under a second; 10 s leaves room for a loaded machine).
SCHEDULER_TIMEOUT = 10


def parse_values(text: str, key: str = "KEY", limit: int | None = None) -> list:
    """``"8:40:4"`` (start:stop:step, stop included when reached), ``"2.5e-3,3e-3"`` or ``"mode"``: a list.

    Errors name ``--param key=text``; a range of more than ``limit`` values (default :data:`MAX_POINTS`) is
    refused before it is made (``n=0:1e15:1`` would need petabytes)."""
    given = f"--param {key}={text}"
    limit = MAX_POINTS if limit is None else limit
    if text.count(":") == 2 and "," not in text:
        try:
            start, stop, step = (float(part) for part in text.split(":"))
        except ValueError:
            raise InputError(f"{given}: a range is start:stop:step of three numbers, e.g. {key}=8:20:4") from None
        if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step)) or step <= 0 or stop < start:
            raise InputError(f"{given}: a range must be start:stop:step with finite numbers, step > 0 and "
                             f"stop >= start")
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > limit:
            lift = "even with --force" if limit >= FORCED_MAX_POINTS else \
                f"without --force (omm_magnets.sweep.MAX_POINTS; --force lifts it to {FORCED_MAX_POINTS})"
            raise InputError(f"{given}: the range has {count:.3g} values; a sweep runs at most {limit} points {lift}: "
                             f"raise the step or narrow the range")
        values = [start + k * step for k in range(int(count))]
        integral = all(float(v).is_integer() for v in (start, stop, step))
        return [int(round(v)) if integral else float(v) for v in values]
    values = [_number_or_text(part) for part in text.split(",") if part != ""]
    if len(values) > limit:
        raise InputError(f"{given}: {len(values)} values; a sweep runs at most {limit} points")
    return values


def _number_or_text(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_assignments(items, option: str) -> dict:
    """``["n=8:40:4", ...]`` into ``{"n": "8:40:4", ...}``; a bad item is an error naming ``option``."""
    result = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key.isidentifier() or value == "":
            raise InputError(f"{option}: expected KEY=VALUE, got {item!r}")
        if key in result:
            raise InputError(f"{option}: {key} given twice")
        result[key] = value.strip()
    return result


@dataclass(frozen=True)
class SweepPoint:
    """One run: the scene and its options (option name -> value, ``None`` for a flag)."""

    scene: str
    options: tuple

    @property
    def key(self) -> str:
        text = json.dumps({"scene": self.scene, "options": list(self.options), "version": __version__},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def argv(self, out: Path) -> list:
        """The ``omm-magnets`` arguments of this point, writing into ``out``."""
        args = ["run", self.scene]
        for name, value in self.options:
            flag = "--" + name.replace("_", "-")
            if value is True or value == "true":
                args.append(flag)
            elif value is not False and value != "false":
                args += [flag, str(value)]
        return args + ["--out", str(out), "--no-progress", "--overwrite"]


def sweep_points(scene: str, params: dict, fixed: dict) -> list:
    """The cartesian product of ``params`` (name -> list of values) with the ``fixed`` options."""
    clash = sorted(set(params) & set(fixed))
    if clash:
        raise InputError(f"--set: {', '.join(clash)} is also swept by --param")
    names = sorted(params)
    points = []
    for values in itertools.product(*(params[name] for name in names)):
        options = tuple(sorted({**fixed, **dict(zip(names, values))}.items()))
        points.append(SweepPoint(scene, options))
    return points


def check_options(scene: str, options) -> None:
    """Every option must be one the scene's run script takes: the error names the unknown key."""
    modules = scene_modules()
    if scene not in modules:
        raise InputError(f"SCENE: unknown scene {scene!r} (known: {', '.join(sorted(modules))})")
    known = {action.dest for action in scene_parser(scene, modules[scene])._actions}
    owned = sorted(set(options) & set(SWEEP_OWNED))
    if owned:
        raise InputError(f"--param/--set: {', '.join(owned)} is not a scene parameter: the sweep sets it for every "
                         f"point ({', '.join(f'{k}: {SWEEP_OWNED[k]}' for k in owned)})")
    unknown = sorted(set(options) - known)
    if unknown:
        raise InputError(f"--param/--set: the {scene} scene has no option {', '.join(unknown)} "
                         f"(known: {', '.join(sorted(known - set(SWEEP_OWNED)))})")


def check_size(params: dict, n_points: int, force: bool = False) -> None:
    """Refuse more than :data:`MAX_POINTS` points unless ``force``: the message counts the values of each key."""
    if n_points > (FORCED_MAX_POINTS if force else MAX_POINTS):
        counts = " x ".join(f"{len(values)} {name}" for name, values in sorted(params.items()))
        if force:
            raise InputError(f"--param: the sweep has {n_points:.3g} points ({counts}); even with --force the limit "
                             f"is {FORCED_MAX_POINTS} points: narrow the grid")
        raise InputError(f"--param: the sweep has {n_points} points ({counts}); the limit is {MAX_POINTS} points "
                         f"(each one a run, each validated before the first runs): narrow the grid or pass --force")


def validate_point(point: "SweepPoint") -> None:
    """Check ``point`` through its scene as ``omm-magnets run`` would (options parsed, the scene built, every
    range and the work limit checked), stopping where the run would make its output directory: an
    :class:`InputError` naming the point and the scene's own message; nothing is written."""
    from .checkpoint import RunOptions, Validated
    stream = io.StringIO()
    where = " ".join(f"{k}={v}" for k, v in point.options) or "(no options)"
    try:
        with contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
            args = scene_parser(point.scene).parse_args(point.argv(Path("unused-validated-only"))[2:])
            args.run_options = RunOptions(validate_only=True, force=bool(getattr(args, "force", False)),
                                          command=point.argv(Path("unused"))[:2])
            args.func(args)
    except Validated:
        return
    except SystemExit:                              # argparse's one-line rejection of a value
        lines = stream.getvalue().strip().splitlines()
        message = lines[-1].split("error: ", 1)[-1] if lines else "a bad option"
        raise InputError(f"--param/--set: point {where}: {message}") from None
    except InputError as error:
        raise InputError(f"--param/--set: point {where}: {error}") from None
    except MemoryError:
        raise InputError(f"--param/--set: point {where}: not enough memory to build it") from None
    raise InputError(f"--param/--set: point {where}: the {point.scene} run script made no output directory; it "
                     f"cannot be validated before it runs")


def run_point(point: SweepPoint, directory: Path) -> dict:
    """Run ``point`` in ``directory`` (skipped when already finished); returns its record."""
    directory = Path(directory)
    marker, summary_path = directory / "point.json", directory / "summary.json"
    record = {"key": point.key, "scene": point.scene, "options": dict(point.options)}
    marked, summary = _json_object(marker), _json_object(summary_path)
    if marked is not None and summary is not None and marked.get("key") == point.key:
        return {**record, "status": "skipped", "summary": summary}
    # not finished, or its point.json / summary.json is damaged (truncated, hand-edited): the point runs again
    directory.mkdir(parents=True, exist_ok=True)
    error = None
    for _ in range(1 + RETRIES):
        stream = io.StringIO()
        try:
            with contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
                args = scene_parser(point.scene).parse_args(point.argv(directory)[2:])
                status = args.func(args)
            summary = _json_object(summary_path) if status == 0 else None
            if summary is not None:
                write_json(marker, record)
                return {**record, "status": "done", "summary": summary}
            error = f"exit status {status}"
        except SystemExit as exit_:          # argparse's rejection of a value
            error = f"bad option (exit {exit_.code}): {stream.getvalue().strip().splitlines()[-1:]}"
        except Exception as caught:          # noqa: BLE001 - a point's failure is reported, never fatal
            error = f"{type(caught).__name__}: {caught}\n{traceback.format_exc(limit=3)}"
    return {**record, "status": "failed", "error": str(error)}


def _json_object(path: Path):
    """The JSON object in ``path``, or None where it is missing, unreadable, damaged or not an object."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):            # missing, unreadable, truncated, not UTF-8, not JSON
        return None
    return data if isinstance(data, dict) else None


def execution_mode(scheduler: str | None, workers: int) -> str:
    """How a sweep runs its points, in words: on the scheduler, on local Dask workers, or one at a time here
    (``workers=0``, or dask.distributed not installed, which is said, naming what --workers asked)."""
    if scheduler is not None:
        return f"on the Dask scheduler at {scheduler}"
    if workers == 0:
        return "one point at a time in this process (--workers 0)"
    try:
        import dask.distributed  # noqa: F401 - only whether it imports
    except ImportError:
        return (f"one point at a time in this process: dask.distributed is not installed, so --workers {workers} "
                f"is not used (pip install 'omm-magnets[sweep]')")
    return f"on {workers} local Dask worker process{'es' if workers > 1 else ''}"


def flatten(data, prefix: str = "") -> dict:
    """Nested dicts to ``a.b.c`` columns; lists of numbers are kept only when short (<= 8)."""
    row = {}
    for key, value in (data or {}).items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            row.update(flatten(value, name + "."))
        elif isinstance(value, (list, tuple)):
            if len(value) <= 8 and all(isinstance(v, (int, float, str, bool)) or v is None for v in value):
                row[name] = json.dumps(value)
        else:
            row[name] = value
    return row


def write_table(records, out: Path) -> Path:
    """``out/sweep.csv`` (and ``sweep.parquet`` with pyarrow): one row a point, options and flattened summary."""
    rows = []
    for record in records:
        row = {"key": record["key"], "status": record["status"], "error": record.get("error", "")}
        row.update({f"option.{k}": v for k, v in record["options"].items()})
        for section in ("results", "theory", "timing"):
            row.update(flatten((record.get("summary") or {}).get(section), f"{section}."))
        rows.append(row)
    columns = list(dict.fromkeys(name for row in rows for name in row))
    path = Path(out) / "sweep.csv"
    partial = path.with_name(".sweep.csv.partial")
    with open(partial, "w", newline="") as stream:
        writer = csv.DictWriter(stream, columns)
        writer.writeheader()
        writer.writerows(rows)
    partial.replace(path)
    try:
        import pyarrow as pa               # optional: Parquet beside the CSV
        import pyarrow.parquet as pq
    except ImportError:
        return path
    pq.write_table(pa.Table.from_pylist([{c: row.get(c) for c in columns} for row in rows]),
                   path.with_suffix(".parquet"))
    return path


def run_sweep(scene: str, params: dict, fixed: dict, out, scheduler: str | None = None, workers: int = 2,
              progress: bool = True, force: bool = False, created: list | None = None,
              validate_only: bool = False) -> list:
    """Run every point of the sweep; returns the records (status ``done``, ``skipped`` or ``failed``).

    Before anything is written or any point runs: every key is checked against the scene, the size against
    :data:`MAX_POINTS` (``force`` lifts it), every point through its scene (:func:`validate_point`), the
    scheduler reached, and ``out`` made writable (directories it makes are appended to ``created``)."""
    check_size(params, math.prod(len(values) for values in params.values()), force)   # before the grid is made
    points = sweep_points(scene, params, fixed)
    if not points:
        raise InputError("--param: the sweep has no points")
    check_options(scene, dict(points[0].options))
    for point in tqdm(points, desc=f"{scene} sweep: checking", unit="point", disable=not progress or len(points) < 20):
        validate_point(point)
    if validate_only:
        if scheduler is not None:
            probe_scheduler(scheduler)
        from .checkpoint import Validated
        raise Validated(out)
    client = _client(scheduler, workers)
    try:
        out = writable_directory("--out", out, created)
    except BaseException:
        _close(client, scheduler)
        raise
    directories = [out / "points" / point.key for point in points]
    print(f"{scene} sweep: {len(points)} point{'s' if len(points) > 1 else ''} "
          f"{execution_mode(scheduler, workers)} -> {out}", flush=True)
    bar = tqdm(total=len(points), desc=f"{scene} sweep", unit="point", disable=not progress)
    records = []
    try:
        if client is None:
            for point, directory in zip(points, directories):
                records.append(run_point(point, directory))
                bar.update()
        else:
            from dask.distributed import as_completed
            futures = client.map(run_point, points, directories, pure=False)
            done = {}
            for future in as_completed(futures):
                done[future.key] = future.result()
                bar.update()
            records = [done[f.key] for f in futures]
    finally:
        bar.close()
        _close(client, scheduler)
    write_table(records, out)
    return records


def _close(client, scheduler) -> None:
    if client is not None:
        cluster = client.cluster if scheduler is None else None
        client.close()                         # the client first: closing the cluster under it logs lost tasks
        if cluster is not None:
            cluster.close()


def _client(scheduler, workers):
    if scheduler is None and workers == 0:
        return None
    try:
        from dask.distributed import Client, LocalCluster   # the optional 'sweep' extra
    except ImportError:
        if scheduler is not None:
            raise InputError("--scheduler: dask.distributed is not installed (pip install 'omm-magnets[sweep]')")
        return None
    if scheduler is not None:
        probe_scheduler(scheduler)
        try:
            return Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (Exception, MemoryError) as error:     # noqa: BLE001 - refused, unreachable, not Dask, not an address
            first = (str(error).strip().splitlines() or [type(error).__name__])[0][:200]
            raise InputError(f"--scheduler: cannot reach a Dask scheduler at {scheduler} within "
                             f"{SCHEDULER_TIMEOUT} s ({type(error).__name__}: {first}); start one (dask scheduler) "
                             f"or give its address as tcp://HOST:PORT") from None
    # Each worker process gets its share of the cores for the native kernels' threads (all of them each would
    # put workers x cores busy threads on the cores); a count the user set is kept.
    share = os.environ.get(THREADS_VARIABLE) or str(max(1, available_cores() // workers))
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR, env={THREADS_VARIABLE: share})
    return Client(cluster)


#: Most bytes of a Dask handshake frame (its msgpack of compression, python and pickle versions is about 60).
HANDSHAKE_MAX_BYTES = 1 << 16


def probe_scheduler(address: str, timeout: float | None = None) -> None:
    """Check, within ``timeout`` seconds in all, that ``tcp://HOST:PORT`` answers as a Dask scheduler: one sends
    its handshake (an 8-byte frame length, then a msgpack naming ``python`` and ``pickle-protocol``) as soon as a
    connection opens. A server that sends nothing (HTTP, a closed port behind a firewall) or something else (SSH's
    banner read as a frame length is exabytes) is refused here, naming ``--scheduler``, before Dask would wait on
    it or try to allocate what it announced. Other schemes (tls://, ucx://) are left to Dask's own timeout."""
    import socket
    import time
    timeout = SCHEDULER_TIMEOUT if timeout is None else timeout
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme != "tcp":
        return
    host, colon, port_text = rest.rstrip("/").rpartition(":")
    host = host.strip("[]")
    if not colon or not host or not port_text.isascii() or not port_text.isdigit() or \
            not 0 < int(port_text) < 65536:
        raise InputError(f"--scheduler: {address!r} is not an address tcp://HOST:PORT (PORT in [1, 65535])")
    deadline = time.monotonic() + timeout
    refused = f"--scheduler: {address} does not answer as a Dask scheduler within {timeout:g} s"
    try:
        with socket.create_connection((host, int(port_text)), timeout=timeout) as connection:
            data = b""
            while len(data) < 8 or len(data) < 8 + int.from_bytes(data[:8], "little"):
                left = deadline - time.monotonic()
                if left <= 0 or (len(data) >= 8 and int.from_bytes(data[:8], "little") > HANDSHAKE_MAX_BYTES):
                    break
                connection.settimeout(left)
                chunk = connection.recv(4096)
                if not chunk:
                    break
                data += chunk
    except socket.timeout:
        raise InputError(f"{refused} (it sent no Dask handshake); start one (dask scheduler) or give its "
                         f"address as tcp://HOST:PORT") from None
    except (OSError, UnicodeError) as error:
        raise InputError(f"--scheduler: cannot reach {address} ({error.strerror or error}); start a Dask "
                         f"scheduler (dask scheduler) or give its address as tcp://HOST:PORT") from None
    if len(data) < 8 or int.from_bytes(data[:8], "little") > HANDSHAKE_MAX_BYTES or b"python" not in data:
        raise InputError(f"{refused} (what it sent, {data[:24]!r}, is not a Dask handshake); give the address of a "
                         f"Dask scheduler as tcp://HOST:PORT")


def summary_table(records) -> list:
    """Printable lines: one per point with its status and its first result."""
    lines = []
    for record in records:
        results = (record.get("summary") or {}).get("results") or {}
        first = next(((k, v) for k, v in results.items() if isinstance(v, (int, float, np.floating))), None)
        shown = f"{first[0]} = {first[1]:.6g}" if first else record.get("error", "")[:80]
        options = " ".join(f"{k}={v}" for k, v in record["options"].items())
        lines.append(f"{record['status']:8s} {options}: {shown}")
    return lines
