"""Sessions as files other tools read: Parquet, CSV and a LeRobot dataset (docs/export.md).

- ``parquet`` / ``csv``: one table per session, one row per cycle record (every record, also
  those between demonstrations, ``demo = -1``), one column per number: a 6-vector field
  ``wrench_ext`` becomes ``wrench_ext.Fx`` .. ``wrench_ext.Tz`` (:func:`columns`), integers keep
  their type.  Beside each table ``NAME.json``: the session's metadata, its demonstrations
  (labels, record ranges) and its events.
- ``lerobot``: a LeRobot dataset, format v3.0 (``data/chunk-000/file-000.parquet``,
  ``meta/info.json``, ``meta/episodes/chunk-000/file-000.parquet``, ``meta/stats.json``,
  ``meta/tasks.parquet``); one episode per demonstration, one frame per cycle record at the
  recording rate.  ``observation.state`` = q, ``observation.velocity`` = dq,
  ``observation.wrench`` = wrench_ext, ``action`` = the task's action field (``dq_cmd`` or
  ``q_cmd``, from the session's ``task`` metadata); every other cycle field is kept as
  ``forcelfd.NAME``; ``timestamp`` is the measured record time from the episode's start.

Writing goes through pyarrow (``pip install "forcelfd[export]"``), imported when used.  Each
file is written as ``NAME.part`` and renamed when complete (:class:`forcelfd.session.OutputFile`):
an existing file is replaced only with ``overwrite``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError, SessionError
from .jsonio import json_default

FORMATS = ("parquet", "csv", "lerobot", "ros2")
LEROBOT_VERSION = "v3.0"
LEROBOT_CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
LEROBOT_FILE_MB = 100  # a data file is closed past this size (LeRobot's default)

WRENCH = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
# component names of the cycle record's vector fields (others: .0, .1, ...)
_COMPONENTS: dict[str, tuple[str, ...]] = {
    **{f: WRENCH for f in ("wrench_raw", "wrench_filtered", "wrench_ext", "payload", "force_cmd_device")},
    **{f: tuple(f"j{i}" for i in range(1, 7)) for f in ("q", "dq", "q_cmd", "dq_cmd")},
    "gauges": tuple(f"sg{i}" for i in range(6)),
    "p_device_handle": ("x", "y", "z"),
    "R_device_handle": tuple(f"r{i}{j}" for i in range(3) for j in range(3)),
}
# LeRobot's conventional names for the fields policies read
LEROBOT_NAMES = {"q": "observation.state", "dq": "observation.velocity", "wrench_ext": "observation.wrench"}


@dataclass(frozen=True)
class ExportConfig:
    """``format``: one of :data:`FORMATS`.  ``action`` (lerobot): the cycle field exported as
    ``action``; None: each session's ``task`` metadata ``action`` (``dq_cmd`` if absent).
    ``overwrite``: replace files of an earlier export in the folder.  ``rate_hz`` (lerobot,
    ros2): keep every n-th record, n = the recording rate / ``rate_hz`` (None: every record;
    a LeRobot dataset's rate is an integer: n must divide the recording rate into one)."""

    format: str
    action: str | None = None
    overwrite: bool = False
    rate_hz: float | None = None

    def __post_init__(self):
        if self.format not in FORMATS:
            raise ConfigError(f"export format must be one of {', '.join(FORMATS)}, got {self.format!r}")
        if self.rate_hz is not None and not (isinstance(self.rate_hz, (int, float)) and 0 < self.rate_hz < 1e6):
            raise ConfigError(f"--rate-hz must be a positive number of Hz, got {self.rate_hz!r}")
        if self.rate_hz is not None and self.format in ("parquet", "csv"):
            raise ConfigError("--rate-hz is for the lerobot and ros2 formats; parquet and csv keep every record")


def require_pyarrow():
    """pyarrow, or an ImportError that says what to install."""
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError as err:
        raise ConfigError('export to Parquet, CSV or LeRobot needs pyarrow: pip install "forcelfd[export]"') from err
    return pyarrow


def columns(dtype: np.dtype) -> list[tuple[str, str, int | None]]:
    """(column name, field, component index or None) of a cycle dtype's flat table."""
    out = []
    for name in dtype.names:
        shape = dtype[name].shape
        if not shape:
            out.append((name, name, None))
            continue
        n = int(np.prod(shape))
        comps = _COMPONENTS.get(name)
        if comps is None or len(comps) != n:
            comps = tuple(str(i) for i in range(n))
        out.extend((f"{name}.{c}", name, i) for i, c in enumerate(comps))
    return out


def flat_table(records: np.ndarray):
    """A pyarrow Table of ``records`` (structured (N,)), one column per number."""
    pa = require_pyarrow()
    arrays, names = [], []
    for col, name, i in columns(records.dtype):
        a = records[name]
        if i is not None:
            a = _rows(a)[:, i]
        arrays.append(pa.array(np.ascontiguousarray(a)))
        names.append(col)
    return pa.table(arrays, names=names)


def _rows(a: np.ndarray) -> np.ndarray:
    """A field's (N, ...) values as (N, numbers per record): a view, also for N = 0."""
    return a.reshape(a.shape[0], int(np.prod(a.shape[1:], dtype=np.int64)))


def records_from_table(table, dtype: np.dtype) -> np.ndarray:
    """The inverse of :func:`flat_table`: (N,) records of ``dtype`` from a table's columns
    (read back by a test, or by a user bringing an export home)."""
    out = np.zeros(table.num_rows, dtype=dtype)
    for col, name, i in columns(dtype):
        values = table.column(col).to_numpy()
        if i is None:
            out[name] = values
        else:
            _rows(out[name])[:, i] = values
    return out


# --------------------------------------------------------------------------- sessions


def _read(path):
    import warnings

    from .session import SessionReader, SessionTruncatedWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SessionTruncatedWarning)
        return SessionReader(path)


def _names(files) -> list[str]:
    """One output name per session: its file stem, made unique by a number when two share it."""
    stems = [Path(f).name.removesuffix(".part").removesuffix(".mcap") for f in files]
    out = []
    for i, s in enumerate(stems):
        clean = re.sub(r"[^A-Za-z0-9_.-]", "_", s) or "session"
        out.append(clean if stems.count(s) == 1 else f"{i:03d}-{clean}")
    return out


def _sidecar(reader, name: str) -> dict:
    """The session's metadata, demonstrations and events (what a table cannot hold)."""
    t = reader.records["t_ns"]
    demos = []
    for d in reader.demos:
        idx = np.flatnonzero(reader.records["demo"] == d.index)
        demos.append({"demo": d.index, "labels": d.labels, "start_ns": d.start_ns, "end_ns": d.end_ns,
                      "complete": d.complete, "damaged": d.damaged, "records": len(d),
                      "first_row": int(idx[0]) if len(idx) else None, "last_row": int(idx[-1]) if len(idx) else None})
    return {"session": name, "source": str(reader.path), "records": len(t), "truncated": reader.truncated,
            "skipped": reader.skipped, "metadata": reader.metadata, "demos": demos,
            "events": [{"kind": e.kind, "t_ns": e.t_ns, **e.data} for e in reader.events]}


class _Files:
    """Every file an export writes, each reserved as NAME.part and renamed when complete."""

    def __init__(self, root: Path, overwrite: bool):
        self.root, self.overwrite, self.written = Path(root), overwrite, []

    def write(self, rel: str, fill) -> Path:
        """``fill(file)`` writes the bytes of ``root/rel``."""
        from .session import OutputFile

        out = OutputFile(self.root / rel, overwrite=self.overwrite)
        try:
            fill(out.file)
        except BaseException:
            out.discard()
            raise
        self.written.append(out.commit())
        return self.written[-1]

    def json(self, rel: str, obj) -> Path:
        text = json.dumps(obj, default=json_default, indent=2, allow_nan=True) + "\n"
        return self.write(rel, lambda f: f.write(text.encode()))


def export(files, out, config: ExportConfig) -> dict:
    """Export the sessions ``files`` into the folder ``out``; returns a summary (files written,
    records and episodes per session).  Raises ConfigError (pyarrow missing, a file exists
    without ``overwrite``), SessionError (a session that does not read)."""
    files = [Path(f) for f in files]
    if not files:
        raise ConfigError("give at least one session file or folder")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} is a file; --out names a folder")
    if config.format == "ros2":
        raise ConfigError("the ros2 format is written by forcelfd.ros2.export_ros2")
    require_pyarrow()
    readers = [_read(f) for f in files]
    names = _names(files)
    sink = _Files(out, config.overwrite)
    if config.format == "lerobot":
        summary = _lerobot(readers, names, sink, config)
    else:
        summary = {"format": config.format, "sessions": []}
        for reader, name in zip(readers, names):
            _table_file(reader, name, sink, config.format)
            summary["sessions"].append({"session": name, "source": str(reader.path), "records": len(reader.records),
                                        "demos": len(reader.demos)})
    summary["out"] = str(out)
    summary["files"] = [str(p.relative_to(out)) for p in sink.written]
    summary["warnings"] = [w for r in readers for w in r.warnings]  # truncated or damaged: read as far as it goes
    return summary


def _table_file(reader, name: str, sink: _Files, fmt: str) -> None:
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    table = flat_table(reader.records)
    if fmt == "parquet":
        meta = {b"forcelfd.session": json.dumps(reader.metadata, default=json_default).encode()}
        table = table.replace_schema_metadata(meta)
        sink.write(f"{name}.parquet", lambda f: pq.write_table(table, f, compression="zstd"))
    else:
        sink.write(f"{name}.csv", lambda f: pcsv.write_csv(table, f))
    sink.json(f"{name}.json", _sidecar(reader, name))


# --------------------------------------------------------------------------- LeRobot v3


def _numpy_dtype_name(dt: np.dtype) -> str:
    return {"f": f"float{dt.itemsize * 8}", "i": f"int{dt.itemsize * 8}", "u": f"uint{dt.itemsize * 8}",
            "b": "bool"}[dt.kind]


def _action_field(reader, config: ExportConfig) -> str:
    action = config.action or reader.metadata.get("task", {}).get("action") or "dq_cmd"
    if action not in reader.records.dtype.names:
        raise ConfigError(f"{reader.path} has no cycle field {action!r} to export as the action; "
                          f"name one with --action ({', '.join(reader.records.dtype.names)})")
    return action


def _fps(readers) -> int:
    """The recording rate shared by every session (the clock's period, else the records')."""
    rates = set()
    for r in readers:
        period = r.metadata.get("clock", {}).get("period_ns")
        if not period and len(r.records) > 1:
            period = float(np.median(np.diff(r.records["t_ns"])))
        if period:
            rates.add(round(1e9 / period))
    if len(rates) > 1:
        raise ConfigError(f"the sessions were recorded at different rates ({sorted(rates)} Hz); a LeRobot dataset "
                          "has one: export them separately")
    return rates.pop() if rates else 1000


def lerobot_features(dtype: np.dtype, action: str) -> dict:
    """``{feature: (cycle field, info.json entry)}`` of a cycle dtype (LeRobot's default
    columns come on top: timestamp, frame_index, episode_index, index, task_index)."""
    out = {}
    for name in dtype.names:
        key = "action" if name == action else LEROBOT_NAMES.get(name, f"forcelfd.{name}")
        shape = dtype[name].shape
        n = int(np.prod(shape)) if shape else 1
        comps = _COMPONENTS.get(name)
        names = list(comps) if comps is not None and len(comps) == n and shape else None
        out[key] = (name, {"dtype": _numpy_dtype_name(dtype[name].base), "shape": [n], "names": names})
    return out


DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def _stats(values: np.ndarray) -> dict:
    """LeRobot's per-feature statistics of (T, D) values: lists of D numbers, count [T]."""
    v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    out = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0), "count": np.array([len(v)])}
    for q in (1, 10, 50, 90, 99):
        out[f"q{q:02d}"] = np.quantile(v, q / 100, axis=0)
    return {k: a.tolist() for k, a in out.items()}


def _column(pa, values: np.ndarray, n: int):
    values = np.ascontiguousarray(values)
    if n == 1:
        return pa.array(values.reshape(-1))
    flat = pa.array(values.reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, n)


def _episodes(readers, names, config):
    """Per demonstration: (session name, reader, demo, its records, task text, action field)."""
    out = []
    for reader, name in zip(readers, names):
        action = _action_field(reader, config)
        task_meta = reader.metadata.get("task", {})
        for d in reader.demos:
            if len(d) == 0:
                continue
            task = str(d.labels.get("task") or task_meta.get("name") or "unknown")
            out.append((name, reader, d, task, action))
    return out


def _lerobot(readers, names, sink: _Files, config: ExportConfig) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    eps = _episodes(readers, names, config)
    if not eps:
        raise SessionError("the sessions hold no demonstration with records: nothing to export as episodes")
    dtypes = {r.records.dtype for r in readers}
    if len(dtypes) > 1:
        raise ConfigError("the sessions have different cycle record layouts (written by different forcelfd "
                          "versions); a LeRobot dataset has one: export them separately")
    actions = {e[4] for e in eps}
    if len(actions) > 1:
        raise ConfigError(f"the sessions' tasks have different actions ({', '.join(sorted(actions))}); "
                          "export them separately or pick one with --action")
    dtype, action = dtypes.pop(), actions.pop()
    fps, every = _fps(readers), 1
    if config.rate_hz is not None:
        every = max(1, round(fps / config.rate_hz))
        if fps % every:
            raise ConfigError(f"--rate-hz {config.rate_hz:g}: a LeRobot dataset's rate is a whole number of Hz and "
                              f"{fps} Hz / {every} is not; choose a rate that divides {fps} Hz")
        fps //= every
    feats = lerobot_features(dtype, action)
    tasks = sorted({e[3] for e in eps})
    task_index = {t: i for i, t in enumerate(tasks)}
    row_bytes = dtype.itemsize + 40
    per_file = max(1, LEROBOT_FILE_MB * (1 << 20) // row_bytes)

    all_stats: dict[str, list] = {}
    ep_rows, files, cur, cur_rows, index = [], [], [], 0, 0
    for ep_i, (sname, reader, d, task, _) in enumerate(eps):
        rec = d.records[::every]
        T = len(rec)
        if cur and cur_rows + T > per_file:
            files.append(cur)
            cur, cur_rows = [], 0
        chunk, file_i = divmod(len(files), LEROBOT_CHUNKS_SIZE)
        t = rec["t_ns"].astype(np.int64)
        frame = {
            "timestamp": ((t - t[0]) / 1e9).astype(np.float32),
            "frame_index": np.arange(T, dtype=np.int64),
            "episode_index": np.full(T, ep_i, np.int64),
            "index": np.arange(index, index + T, dtype=np.int64),
            "task_index": np.full(T, task_index[task], np.int64),
        }
        for key, (field, _) in feats.items():
            frame[key] = rec[field].reshape(T, -1)
        cur.append(frame)
        cur_rows += T
        ep_stats = {k: _stats(v) for k, v in frame.items()}
        for k, s in ep_stats.items():
            all_stats.setdefault(k, []).append(frame[k])
        row = {"episode_index": ep_i, "tasks": [task], "length": T,
               "data/chunk_index": chunk, "data/file_index": file_i,
               "dataset_from_index": index, "dataset_to_index": index + T,
               "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
               "forcelfd/session": sname, "forcelfd/demo": d.index, "forcelfd/complete": d.complete,
               "forcelfd/damaged": d.damaged, "forcelfd/labels": json.dumps(d.labels, default=json_default)}
        for k, s in ep_stats.items():
            for stat, v in s.items():
                row[f"stats/{k}/{stat}"] = v
        ep_rows.append(row)
        index += T
    files.append(cur)

    info_features = {k: f for k, (_, f) in feats.items()} | DEFAULT_FEATURES
    for n, frames in enumerate(files):
        chunk, file_i = divmod(n, LEROBOT_CHUNKS_SIZE)
        cols = {k: np.concatenate([f[k] for f in frames]) for k in frames[0]}
        table = pa.table({k: _column(pa, v, info_features[k]["shape"][0]) for k, v in cols.items()})
        sink.write(f"data/chunk-{chunk:03d}/file-{file_i:03d}.parquet",
                   lambda f, table=table: pq.write_table(table, f, compression="snappy"))

    sink.write("meta/episodes/chunk-000/file-000.parquet",
               lambda f: pq.write_table(pa.Table.from_pylist(ep_rows), f, compression="snappy"))
    sink.write("meta/tasks.parquet", lambda f: pq.write_table(_tasks_table(pa, tasks), f))
    stats = {k: _stats(np.concatenate(v)) for k, v in all_stats.items()}
    sink.json("meta/stats.json", stats)
    info = {
        "codebase_version": LEROBOT_VERSION,
        "robot_type": _robot_type(readers),
        "total_episodes": len(eps),
        "total_frames": index,
        "total_tasks": len(tasks),
        "chunks_size": LEROBOT_CHUNKS_SIZE,
        "data_files_size_in_mb": LEROBOT_FILE_MB,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(eps)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "features": info_features,
    }
    sink.json("meta/info.json", info)
    sink.json("meta/forcelfd.json", {"action": action, "fields": {k: f for k, (f, _) in feats.items()},
                                     "sessions": [_sidecar(r, n) for r, n in zip(readers, names)]})
    _remove_stale(sink)
    return {"format": "lerobot", "episodes": len(eps), "frames": index, "fps": fps, "every": every, "tasks": tasks,
            "action": action, "data_files": len(files)}


def _remove_stale(sink: _Files) -> None:
    """With ``overwrite``: an earlier export's data and episode files that this one did not
    write would be read as part of the dataset (LeRobot globs ``chunk-*/file-*.parquet``)."""
    written = {p.resolve() for p in sink.written}
    for sub in ("data", "meta/episodes"):
        for p in (sink.root / sub).glob("chunk-*/file-*.parquet"):
            if p.resolve() not in written:
                p.unlink()


def _robot_type(readers) -> str | None:
    kinds = {r.metadata.get("devices", {}).get("arm", {}).get("kind") for r in readers}
    kinds.discard(None)
    return kinds.pop() if len(kinds) == 1 else None


def _tasks_table(pa, tasks: list[str]):
    """``meta/tasks.parquet``: what pandas writes for LeRobot's ``DataFrame({"task_index": ...},
    index=Index(tasks, name="task"))``, so ``pandas.read_parquet`` gives the task as the index."""
    pandas_meta = {
        "index_columns": ["task"], "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0",
    }
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


__all__ = ["DEFAULT_FEATURES", "FORMATS", "ExportConfig", "columns", "export", "flat_table", "lerobot_features",
           "records_from_table", "require_pyarrow"]
