"""Session files: one MCAP file per teaching session (see ``docs/session.md``).

Topics
------
``/cycle``   one message per 1 kHz cycle, ROS 1 encoded (schema encoding ``ros1msg``).
             The message definition uses only fixed-size primitive arrays, so its ROS 1
             serialisation is exactly one packed little-endian row of :data:`CYCLE_DTYPE`:
             writing is ``row.tobytes()`` and reading is ``np.frombuffer``.  The schema text
             *is* the dtype description: a reader parses it back, so files written with an
             older field list still read (their fields, by name).
``/events``  JSON messages (schema encoding ``jsonschema``): ``demo_start`` / ``demo_end``
             with their labels (task, initial position, fill level, teacher seed, success),
             supervisor events, anything else the loop reports.

Metadata records (name -> JSON values): ``forcelfd.session`` (format version, versions of
the toolkit and libraries) plus whatever the caller passes (device configuration,
calibration, filter taps, identified payload, task config) and, on a clean close,
``forcelfd.summary`` (records written, dropped, events).

The writer never blocks the loop: :meth:`SessionWriter.put` appends bytes to a bounded
queue (counting drops when it is full) and a background thread serialises, compresses
and writes.  With ``block=True`` (the simulated clock: no deadline, no record may be lost)
there is no thread: ``put`` writes each batch of records itself.  Chunks are closed and flushed to the OS at least every 0.5 s of records (and
of wall time) and after every ``demo_end``, so a process killed with SIGKILL leaves a file
with every completed demonstration and all but the last ~0.5 s of the current one.
:class:`SessionReader` reads such files (no summary, a chunk cut in half) with a warning.

A session is written as ``NAME.part``, created exclusively and locked (:class:`OutputFile`),
and renamed to ``NAME`` when closed, also after a write error, which stops the recording at
once; a killed recording's ``.part`` is renamed by its reader (:func:`recover_part`).  The
reader skips damaged chunks and reads every intact one (``SessionReader.skipped``), within
bounds on what a file can make it allocate (:data:`MAX_CHUNK_BYTES`, :data:`MAX_CHUNK_RATIO`,
:data:`MAX_RECORDS`, :data:`MAX_EVENTS`).
"""

from __future__ import annotations

import collections
import errno
import io
import json
import os
import re
import struct
import threading
import time
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, DataError, ForceLfdError, SessionError
from .jsonio import file_kind, json_default

FORMAT_VERSION = 1
CYCLE_TOPIC = "/cycle"
EVENT_TOPIC = "/events"
CYCLE_SCHEMA_NAME = "forcelfd/Cycle"
EVENT_SCHEMA_NAME = "forcelfd.Event"
META_SESSION = "forcelfd.session"
META_SUMMARY = "forcelfd.summary"
# Without a writer thread a due chunk waits for a slack long enough to close it, but no longer
# than this many chunk periods (0.25 s at the wall clock's 50 ms chunks): a kill then loses that
# chunk and the records still queued (a few while the loop finds slack; a loop late for seconds
# writes a batch a cycle once half the queue is full, so up to that half)
FORCE_CLOSE_PERIODS = 5

# (name, ROS 1 primitive type, count, unit/meaning).  Append new fields at the end; a
# reader takes the layout from each file's own schema, never from this list.
CYCLE_FIELDS: tuple[tuple[str, str, int, str], ...] = (
    ("t_ns", "int64", 1, "cycle deadline on the loop clock, ns"),
    ("cycle", "int64", 1, "cycle number from 0 (gaps = skipped periods)"),
    ("lateness_ns", "int64", 1, "cycle start minus its deadline, ns"),
    ("t_read_ns", "int64", 1, "time reading the devices (bus I/O), ns"),
    ("t_compute_ns", "int64", 1, "time in safety, compensation, filter, rendering, mapping, ns"),
    ("t_write_ns", "int64", 1, "time sending the force, the arm command (and pipelined requests), ns"),
    ("skipped", "uint32", 1, "whole periods skipped just before this cycle (overrun)"),
    ("ft_t_ns", "int64", 1, "time the F/T reply arrived, ns"),
    ("ft_stale", "uint8", 1, "1 = no valid F/T reply this cycle"),
    ("ft_status", "uint32", 1, "F/T status word"),
    ("gauges", "float64", 6, "raw strain gauges (counts)"),
    ("wrench_raw", "float64", 6, "tared sensor wrench, sensor frame, unfiltered, N and N m"),
    ("wrench_filtered", "float64", 6, "CLS FIR of wrench_raw"),
    ("wrench_ext", "float64", 6, "CLS FIR of (wrench_raw - payload): external wrench, sensor frame"),
    ("payload", "float64", 6, "identified bias + predicted payload reading at q, dq, ddq, unfiltered"),
    ("haptic_t_ns", "int64", 1, "time the handle state arrived, ns"),
    ("haptic_stale", "uint8", 1, "1 = no valid handle state this cycle"),
    ("p_device_handle", "float64", 3, "handle position in the device frame, m"),
    ("R_device_handle", "float64", 9, "handle orientation in the device frame, row-major"),
    ("buttons", "uint32", 1, "handle buttons, bit 0 = clutch"),
    ("force_cmd_device", "float64", 6, "wrench sent to the device after clamping, device frame"),
    ("q", "float64", 6, "measured joint positions, rad"),
    ("dq", "float64", 6, "measured joint velocities, rad/s"),
    ("q_cmd", "float64", 6, "commanded joint positions, rad (the pouring action)"),
    ("dq_cmd", "float64", 6, "commanded joint velocities, rad/s (the ball-in-box action)"),
    ("supervisor_state", "uint8", 1, "forcelfd.safety.State"),
    ("supervisor_flags", "uint32", 1, "forcelfd.safety.Flag bits active this cycle"),
    ("demo", "int32", 1, "demonstration index, -1 between demonstrations"),
    ("t_force_ns", "int64", 1, "end of the read to the force sent: the haptic channel's compute and send, ns"),
)

_ROS_TO_NUMPY = {
    "bool": "u1", "byte": "i1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "<i2",
    "uint16": "<u2", "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8",
    "float32": "<f4", "float64": "<f8",
}


def _dtype_of(fields) -> np.dtype:
    spec = []
    for name, ros_type, count, *_ in fields:
        base = _ROS_TO_NUMPY[ros_type]
        spec.append((name, base, (count,)) if count > 1 else (name, base))
    return np.dtype(spec)  # packed (align=False): exactly the ROS 1 serialisation


def _schema_text(fields) -> str:
    lines = ["# forcelfd 1 kHz cycle record. SI units; wrench [Fx,Fy,Fz,Tx,Ty,Tz]."]
    for name, ros_type, count, doc in fields:
        t = f"{ros_type}[{count}]" if count > 1 else ros_type
        lines.append(f"{t} {name}  # {doc}")
    return "\n".join(lines) + "\n"


_FIELD_RE = re.compile(r"^([a-z0-9]+)(?:\[(\d+)\])?\s+([A-Za-z][A-Za-z0-9_]*)$")


def parse_cycle_schema(text: str) -> np.dtype:
    """The numpy dtype of a ``ros1msg`` definition made of fixed-size primitive fields.

    Raises SessionError for anything else (variable arrays, strings, nested types).
    """
    fields = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or "=" in line:  # blank, comment or constant
            continue
        m = _FIELD_RE.match(line)
        if m is None or m.group(1) not in _ROS_TO_NUMPY:
            raise SessionError(f"cycle schema line {raw.strip()!r} is not a fixed-size primitive field; "
                               "this file was not written by forcelfd")
        fields.append((m.group(3), m.group(1), int(m.group(2) or 1)))
    if not fields:
        raise SessionError("cycle schema has no fields; this file was not written by forcelfd")
    if sum(n for *_, n in fields) > 1 << 20:
        raise SessionError("cycle schema declares more than 2**20 values a record; this file was not written by forcelfd")
    try:
        dtype = _dtype_of(fields)
    except (ValueError, TypeError) as err:  # a name twice, ...
        raise SessionError(f"cycle schema is not a record layout ({err}); this file was not written by forcelfd") from err
    if dtype.itemsize == 0:
        raise SessionError("cycle schema has only empty fields; this file was not written by forcelfd")
    return dtype


CYCLE_DTYPE: np.dtype = _dtype_of(CYCLE_FIELDS)
CYCLE_SCHEMA: str = _schema_text(CYCLE_FIELDS)

EVENT_JSONSCHEMA = {
    "type": "object",
    "title": "forcelfd event",
    "properties": {
        "kind": {"type": "string", "description": "demo_start, demo_end, supervisor, ..."},
        "t_ns": {"type": "integer", "description": "loop clock, ns"},
        "demo": {"type": "integer", "description": "demonstration index"},
    },
    "required": ["kind", "t_ns"],
    "additionalProperties": True,
}


def new_record(n: int | None = None, fields=None) -> np.ndarray:
    """A zeroed cycle record (shape ``()``), or ``n`` of them, with ``demo = -1``.
    ``fields``: the layout (default :data:`CYCLE_FIELDS`; :func:`cycle_fields` for one with
    extra fields appended)."""
    dtype = CYCLE_DTYPE if fields is None else _dtype_of(fields)
    rec = np.zeros(() if n is None else (n,), dtype=dtype)
    rec["demo"] = -1
    return rec


def cycle_fields(extra=()) -> tuple:
    """:data:`CYCLE_FIELDS` with ``extra`` appended: (name, ROS 1 primitive type, count,
    meaning) each, as a caller's own per-cycle fields (a teaching session's who-is-in-control,
    :func:`forcelfd.arbitration.record_fields`).  Raises ConfigError for a name already there,
    a name the schema cannot carry, an unknown type or a count below 1."""
    extra = tuple(tuple(f) for f in extra)
    names = {f[0] for f in CYCLE_FIELDS}
    for f in extra:
        if len(f) != 4:
            raise ConfigError(f"a cycle field is (name, type, count, meaning), got {f!r}")
        name, ros_type, count, _ = f
        if not (isinstance(name, str) and re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name)):
            raise ConfigError(f"cycle field name {name!r} is not a schema identifier (letters, digits, _)")
        if name in names:
            raise ConfigError(f"cycle field {name!r} is there twice")
        if ros_type not in _ROS_TO_NUMPY:
            raise ConfigError(f"cycle field {name!r}: type {ros_type!r} is not one of {', '.join(_ROS_TO_NUMPY)}")
        if not (isinstance(count, int) and count >= 1):
            raise ConfigError(f"cycle field {name!r}: count must be an integer >= 1, got {count!r}")
        names.add(name)
    return CYCLE_FIELDS + extra


def _versions() -> dict:
    from .provenance import installed_versions

    return {"format": FORMAT_VERSION, **installed_versions(("forcelfd", "mcap", "numpy", "pin", "mujoco", "python-can"),
                                                          python=False)}


def _encode_metadata(name: str, values: dict) -> dict[str, str]:
    if not isinstance(values, dict):
        raise ConfigError(f"session metadata {name!r} must be a dict of JSON values, got {type(values).__name__}")
    try:
        return {str(k): json.dumps(v, default=json_default) for k, v in values.items()}
    except (TypeError, ValueError) as err:
        raise ConfigError(f"session metadata {name!r} is not JSON serialisable: {err}") from err


# The reader's bounds on what a file can make it allocate (docs/session.md, "Damaged files"):
# a chunk declaring more than MAX_CHUNK_BYTES uncompressed, or more than MAX_CHUNK_RATIO times
# its compressed size, is skipped before it is decompressed.  forcelfd's chunks hold at most
# 1 s of records (about 0.7 MB); the most compressible ones, records of zeros but for the times,
# shrink 111:1 with zstd and 41:1 with lz4 (measured, docs/session.md).
MAX_CHUNK_BYTES = 256 << 20
MAX_CHUNK_RATIO = 1000
# ... and a file holding more cycle records or events than these is refused as it is read, before
# they are decoded (a crafted file of tiny messages would otherwise make millions of objects from
# each MiB: about 100 bytes of Python per message whatever its size).  2**23 records are 2.3 h at
# 1 kHz (about 6 GB of records: more than a teaching session, and than this reader can hold);
# forcelfd writes a few events per demonstration and one per supervisor transition.  The writer
# stops a recording at MAX_RECORDS, so it never writes a file its reader refuses.
MAX_RECORDS = 1 << 23
MAX_EVENTS = 1 << 20


# --------------------------------------------------------------------------- output files

PART_SUFFIX = ".part"


def part_path(path) -> Path:
    """Where a file being written to ``path`` lives until it is complete: ``NAME.part``."""
    path = Path(path)
    return path.with_name(path.name + PART_SUFFIX)


def is_locked(path: Path) -> bool:
    """Some process holds ``path``'s write lock (the writer of a ``.part`` file is alive)."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)  # releases our shared lock, if we took it


def _size(path: Path) -> int | None:
    try:
        return os.path.getsize(path)
    except OSError:
        return None


def _place(src: Path, dst: Path, replace: bool) -> None:
    """Rename ``src`` to ``dst``; unless ``replace``, FileExistsError when ``dst`` exists, decided
    atomically by a hard link where the filesystem has them (FAT has not: checked, then renamed)."""
    if replace:
        os.replace(src, dst)
        return
    try:
        os.link(src, dst)
    except FileExistsError:
        raise
    except OSError:  # no hard links here (EPERM, ENOTSUP, ...)
        if os.path.lexists(dst):
            raise FileExistsError(errno.EEXIST, "File exists", str(dst)) from None
        os.rename(src, dst)
        return
    os.unlink(src)


class OutputFile:
    """A file being written, reserved at once: ``NAME.part`` beside ``path`` is created
    exclusively and write-locked (``flock``) for as long as it is open, and :meth:`commit`
    renames it to ``path``, replacing an existing ``path`` only with ``overwrite``.

    So a second writer of the same name fails at once, a reader never finds half a file under
    the name, and the lock tells a live writer's ``.part`` from one a killed process left (the
    kernel drops the lock with the process).  ``file``: the binary file object.  A writer that
    makes its own temporary file and renames it (``Policy.save``) may write to ``part``: the
    name stays taken.  As a context manager it commits on success and discards on an error.

    Raises ConfigError when ``path`` exists (without ``overwrite``) or is a folder, when
    another process is writing it, or when a killed writer's ``.part`` holds data (a
    session's is first recovered into a free ``path``, :func:`recover_part`); ``error``
    (default SessionError) when the file cannot be created.
    """

    def __init__(self, path, overwrite: bool = False, error=SessionError):
        self.path, self.part, self.overwrite = Path(path), part_path(path), bool(overwrite)
        self.committed, self._error = False, error
        if self.path.is_dir():
            raise ConfigError(f"{self.path} is a folder; name a file")
        if not self.overwrite and os.path.lexists(self.path):
            raise ConfigError(f"{self.path} exists; choose another name or pass --overwrite")
        self._made = [d for d in (self.path.parent, *self.path.parent.parents) if not d.exists()]
        above = self._made[-1].parent if self._made else self.path.parent  # the nearest that exists
        if not above.is_dir():
            raise ConfigError(f"{above} is a file, not a folder; choose another place for {self.path.name}")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.file = self._reserve()
        except FileExistsError:
            raise self._taken() from None
        except OSError as err:
            raise error(f"cannot create {self.path}: {err.strerror or err}") from err

    def _reserve(self):
        """A new locked file under a unique name, linked to ``NAME.part`` (FileExistsError when
        there is one): the ``.part`` never exists unlocked while its writer lives."""
        import fcntl

        for _ in range(2):
            tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{time.monotonic_ns()}.new")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                _place(tmp, self.part, replace=False)
            except FileExistsError:
                os.close(fd)
                if is_locked(self.part) or _size(self.part) != 0:
                    raise
                self.part.unlink(missing_ok=True)  # a killed writer's empty .part holds nothing
                continue
            except BaseException:
                os.close(fd)
                raise
            finally:
                tmp.unlink(missing_ok=True)
            return os.fdopen(fd, "wb")
        raise FileExistsError(errno.EEXIST, "File exists", str(self.part))

    def _taken(self) -> ConfigError:
        if is_locked(self.part):
            return ConfigError(f"{self.path} is being written by another process ({self.part.name} is locked)")
        if self.path.suffix == ".mcap" and recover_part(self.path):
            return ConfigError(f"{self.path} was recovered from a recording that was killed ({self.part.name}); "
                               "choose another name, or pass --overwrite to replace it")
        both = f" and {self.path} exists" if os.path.lexists(self.path) else ""
        return ConfigError(f"{self.part} is left by a writer that was killed{both}; move it away (a session's "
                           ".part reads as it is: forcelfd inspect FILE.part)")

    def commit(self) -> Path:
        """Flush, rename ``NAME.part`` to ``path`` (the lock still held), close.  Raises
        ConfigError when ``path`` appeared meanwhile: the data stays in ``NAME.part``."""
        if self.committed:
            return self.path
        self.committed = True
        try:
            try:
                self.file.flush()
            except OSError:
                pass  # a full disk: what reached it is kept
            try:
                _place(self.part, self.path, replace=self.overwrite)
            except FileExistsError:
                raise ConfigError(f"{self.path} appeared while it was being written; the new file is kept "
                                  f"as {self.part}") from None
            except OSError as err:
                raise self._error(f"cannot rename {self.part.name} to {self.path}: {err.strerror or err}; the "
                                  f"file is kept as {self.part}") from err
        finally:
            try:
                self.file.close()
            except OSError:
                pass
        return self.path

    def __enter__(self) -> "OutputFile":
        return self

    def __exit__(self, exc_type, *exc) -> bool:
        if exc_type is None:
            self.commit()
        else:
            self.discard()
        return False

    def discard(self) -> None:
        """Close and remove ``NAME.part`` and the folders made for it (nothing worth keeping
        was written)."""
        if not self.committed:
            self.committed = True
            try:
                self.file.close()
            except OSError:
                pass
            self.part.unlink(missing_ok=True)
            for folder in self._made:  # innermost first; one that holds anything stays
                try:
                    folder.rmdir()
                except OSError:
                    break


def recover_part(path) -> bool:
    """Rename the ``.part`` of a session whose writer was killed to ``path`` (a reader's
    recovery, docs/session.md); False when there is none, its writer is alive (locked), it is
    empty, or ``path`` exists."""
    path = Path(path)
    part = part_path(path)
    try:
        if not _size(part) or is_locked(part):
            return False
        _place(part, path, replace=False)
    except OSError:
        return False
    return True


# --------------------------------------------------------------------------- writer

_COMPRESSION = ("zstd", "lz4", "none")
INLINE_BATCH = 256  # records a blocking writer gathers before it writes them (in the caller's thread)


class SessionWriter:
    """Record one session to ``path`` (an MCAP file) from a background thread.

    ``metadata``: ``{record name: {key: JSON value}}`` written at the start.
    ``queue_size``: records the queue holds (4096 = 4 s at 1 kHz) before ``put`` drops.
    ``block``: never drop a record: the caller's thread writes them itself, in batches of
    ``INLINE_BATCH`` (no writer thread).  Only for the simulated clock, which has no deadline
    and must not lose records: a writer thread there costs more than the writing, because
    every hand-off of the GIL to it can wait for the OS to run it (on a loaded 2-core
    machine, milliseconds; ``forcelfd bench loop`` measures both).
    ``chunk_period_ns``: close and flush a chunk after this much record time (and, without
    ``block``, wall time).
    ``thread``: False = no writer thread either: the owner calls :meth:`write_pending` when
    it has time (the wall-clock loop, in each cycle's slack); ``put`` still never blocks.
    ``compression``: ``"zstd"`` (default, see docs/session.md for the measurement), ``"lz4"``
    or ``"none"``.  ``message_index``: False leaves out MCAP's per-chunk message indexes (optional
    in the format: readers, ours and Foxglove, find every message through the chunk index; most
    of a chunk's closing cost is building them in Python, which the wall-clock slack writer
    cannot afford).  ``fields``: the record layout (default :data:`CYCLE_FIELDS`).
    ``max_records``: the most records a file gets (default the reader's bound,
    :data:`MAX_RECORDS`): the next :meth:`put` raises SessionError and the file stays readable.

    ``path``: the session file, written as ``NAME.part`` (created exclusively, locked) and
    renamed to ``path`` when closed (:class:`OutputFile`, which ``path`` may also be: a
    name reserved earlier); an existing ``path`` is replaced only with ``overwrite``.  It may
    also be a binary file object (tests use a slow one and a full one).

    Raises ConfigError when ``path`` exists or is being written, SessionError when it cannot
    be created.  A write error (disk full) stops the recording: the file is closed and renamed
    into place at once with what reached the disk, and the next :meth:`put` raises
    SessionError (so does :meth:`close`).

    :meth:`add_chunk_listener` is told of every chunk close (a public hook: nothing is
    replaced); with none registered a close pays one test of an empty list.
    """

    def __init__(self, path, metadata: dict | None = None, *, queue_size: int = 4096, block: bool = False,
                 chunk_period_ns: int = 500_000_000, compression: str = "zstd", fields=CYCLE_FIELDS,
                 thread: bool = True, message_index: bool = True, overwrite: bool = False,
                 max_records: int = MAX_RECORDS):
        if queue_size < 1:
            raise ConfigError(f"queue_size must be at least 1, got {queue_size}")
        if compression not in _COMPRESSION:
            raise ConfigError(f"compression must be one of {', '.join(_COMPRESSION)}, got {compression!r}")
        if not 0 < chunk_period_ns <= 1_000_000_000:
            raise ConfigError("chunk_period_ns must be in (0, 1 s] so a killed session loses at most 1 s")
        self._fields = tuple(fields)
        self._max_records = int(max_records)
        self._message_index = bool(message_index)
        self._dtype = _dtype_of(self._fields)
        meta = {META_SESSION: _versions()}
        for name, values in (metadata or {}).items():
            meta[str(name)] = values
        self._meta = [(n, _encode_metadata(n, v)) for n, v in meta.items()]
        if isinstance(path, OutputFile):
            self._out = path
        elif hasattr(path, "write"):
            self._out = None
        else:
            self._out = OutputFile(path, overwrite=overwrite)
        self._file = self._out.file if self._out is not None else path
        self._path = self._out.path if self._out is not None else path
        self._queue_size = queue_size
        self._block = block
        self._chunk_period_ns = chunk_period_ns
        # ``block`` (the simulated clock): chunks close on record time alone, so the same seed
        # gives the same file on a busy machine; a kill then loses at most a chunk of records
        self._wall_flush = not block
        self._compression = compression
        self._q: collections.deque = collections.deque()
        self.dropped = 0
        self.put_count = 0
        self.written = 0
        self.events_written = 0
        self.error: BaseException | None = None
        self._closing = threading.Event()
        self._closed = False
        self._itemsize = self._dtype.itemsize
        self._thread: threading.Thread | None = None
        self._inline = block or not thread
        # Without a thread (the owner's slack): a chunk is closed (compressed, written) only when
        # the time left covers what recent closes took (:attr:`close_cost_ns`); else it stays open
        # into a later slack, up to FORCE_CLOSE_PERIODS chunk periods.
        self._defer = not block and not thread
        self._flush_due = False
        self._close_costs: collections.deque = collections.deque([200_000], maxlen=8)
        self._chunk_listeners: list = []
        if self._inline:
            self._guarded(self._open)
        else:
            self._thread = threading.Thread(target=self._run, name="session-writer", daemon=True)
            self._thread.start()

    # -- loop side (must stay cheap: no locks, no I/O) --------------------------------
    def put(self, record) -> bool:
        """Queue one cycle record (a ``CYCLE_DTYPE`` scalar or shape-() array).

        Returns False (and counts a drop) when the queue is full; never blocks unless the
        writer was built with ``block=True``.  Raises SessionError once a write has failed
        (disk full): the recording stops at once, not at :meth:`close`.
        """
        if self.error is not None:
            raise self._failure()
        data = record.tobytes()
        if len(data) != self._itemsize:
            raise DataError(f"cycle record has {len(data)} bytes, expected {self._itemsize}; "
                            "build it with forcelfd.session.new_record()")
        if self.put_count >= self._max_records:  # a file its reader would refuse: stop here
            raise SessionError(f"{self._path} holds {self._max_records} records, the most a session may have "
                               "(forcelfd.session.MAX_RECORDS); the recording stopped: record the rest in another file")
        self.put_count += 1
        q = self._q
        if self._block:  # this thread writes, now
            q.append(data)
            if len(q) >= INLINE_BATCH:
                self._guarded(self._drain, len(q))
                if self.error is not None:
                    raise self._failure()
            return True
        if len(q) >= self._queue_size:
            self.dropped += 1
            return False
        q.append(data)
        return True

    def event(self, kind: str, t_ns: int | None = None, **labels) -> None:
        """Queue an event (never dropped).  ``t_ns`` defaults to the last record's time."""
        msg = {"kind": str(kind), "t_ns": None if t_ns is None else int(t_ns)}
        msg.update(labels)
        self._q.append(msg)

    @property
    def close_cost_ns(self) -> int:
        """What a chunk's close is expected to take: the second slowest of the last 8 closes
        (one outlier, a close the host interrupted, does not hold the next ones back)."""
        costs = sorted(self._close_costs)
        return costs[-2] if len(costs) > 1 else costs[0]

    def write_pending(self, until_ns: int, close_by_ns: int | None = None) -> int:
        """Without a writer thread (``thread=False``): write queued records until
        ``time.monotonic_ns()`` reaches ``until_ns`` (the wall-clock loop calls this in each
        cycle's slack, so no other thread takes the interpreter lock at a deadline).
        When the queue is more than half full, one batch is written even with no time left:
        a loop that stays late for seconds then loses no record (a batch costs that cycle tens
        of microseconds).  A chunk due to close is closed only when it would end by
        ``close_by_ns`` (default ``until_ns``) at :attr:`close_cost_ns`, or once it has stayed
        open ``FORCE_CLOSE_PERIODS`` times ``chunk_period_ns``; until then no more records are
        written either.  Returns how many items were written."""
        n = 0
        q, clock = self._q, time.monotonic_ns
        close_by = until_ns if close_by_ns is None else close_by_ns
        if len(q) > self._queue_size // 2 and self.error is None:
            self._guarded(self._drain, 8)
            n += 8
        while self.error is None:
            if self._flush_due:
                t0 = clock()
                if t0 + self.close_cost_ns > close_by and t0 - self._chunk_wall0 < FORCE_CLOSE_PERIODS * self._chunk_period_ns:
                    break
                self._guarded(self._flush)
                self._close_costs.append(clock() - t0)
            elif q and clock() < until_ns:
                self._guarded(self._drain, 8)
                n += 8
            else:
                break
        return n

    def add_chunk_listener(self, fn) -> None:
        """``fn(t_start_ns, t_end_ns, estimate_ns)`` after each chunk close (the MCAP chunk
        compressed and handed to the OS; ``time.monotonic_ns`` times; ``estimate_ns``: what
        :attr:`close_cost_ns` expected when it started).  It runs in the thread that closes:
        the writer thread, or the owner's (``block``, ``thread=False``: the wall-clock loop's
        slack), so it must be cheap and must not raise (an error stops the writing, as a disk
        error does)."""
        self._chunk_listeners.append(fn)

    def add_metadata(self, name: str, values: dict) -> None:
        """Queue a metadata record (for values known only later, e.g. an identified payload)."""
        self._q.append((str(name), _encode_metadata(name, values)))

    def close(self, timeout: float | None = 30.0) -> dict:
        """Write what is queued, the summary and the index; close the file.

        Returns the summary dict.  Raises SessionError if the writer thread failed.
        """
        if not self._closed:
            self._closed = True
            self._closing.set()
            if self._inline:
                self._guarded(self._drain, len(self._q))
                self._guarded(self._finish)
                self._close_file()
            else:
                self._thread.join(timeout)
                if self._thread.is_alive():
                    raise SessionError(f"session writer did not finish within {timeout} s; the disk is too slow")
        if self.error is not None:
            raise self._failure()
        return self.summary()

    def _failure(self) -> SessionError:
        """The one-line error of a failed write (the first one)."""
        err = self.error
        if isinstance(err, ForceLfdError):
            return err
        why = getattr(err, "strerror", None) or str(err) or type(err).__name__
        where = f"; {self._path} keeps what reached the disk" if self._out is not None else ""
        failure = SessionError(f"writing {self._path} failed: {why}; the recording stopped{where}")
        failure.__cause__ = err
        return failure

    def summary(self) -> dict:
        return {"records": self.written, "dropped": self.dropped, "put": self.put_count,
                "events": self.events_written}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # -- writing (the writer thread, or the caller's thread with ``block``) ------------
    def _run(self) -> None:
        try:
            self._open()
            self._drain_loop()
            self._finish()
        except BaseException as err:  # reported by close(); the loop must keep running
            self.error = err
        finally:
            self._close_file()

    def _guarded(self, fn, *args) -> None:
        """Run a writing step in the caller's thread; the first error stops writing."""
        if self.error is not None:
            return
        try:
            fn(*args)
        except Exception as err:  # reported by close(), like the writer thread's
            self.error = err
            self._close_file()

    def _open(self) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        ctype = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        index = IndexType.ALL if self._message_index else IndexType.ALL & ~IndexType.MESSAGE
        w = Writer(self._file, chunk_size=8 << 20, compression=ctype[self._compression], index_types=index)
        w.start(profile="", library=f"forcelfd session {FORMAT_VERSION}")
        cyc_schema = w.register_schema(CYCLE_SCHEMA_NAME, "ros1msg", _schema_text(self._fields).encode())
        ev_schema = w.register_schema(EVENT_SCHEMA_NAME, "jsonschema", json.dumps(EVENT_JSONSCHEMA).encode())
        self._w, self._cyc = w, w.register_channel(CYCLE_TOPIC, "ros1", cyc_schema)
        self._ev = w.register_channel(EVENT_TOPIC, "json", ev_schema)
        for name, values in self._meta:
            w.add_metadata(name, values)
        w.flush()
        self._last_t = 0
        self._chunk_t0: int | None = None
        self._chunk_wall0 = time.monotonic_ns()

    def _finish(self) -> None:
        self._w.add_metadata(META_SUMMARY, _encode_metadata(META_SUMMARY, self.summary()))
        self._w.finish()
        self._file.flush()

    def _close_file(self) -> None:
        """Rename the file into place (also after a write error: what was written is kept)."""
        if self._out is not None:
            try:
                self._out.commit()
            except ForceLfdError as err:
                if self.error is None:
                    self.error = err

    def _drain_loop(self) -> None:
        while True:
            closing = self._closing.is_set()
            n = self._drain(max_items=64)
            if closing:
                if n == 0:
                    return
            elif n == 0:
                time.sleep(0.005)
            elif n < 64:
                time.sleep(0.001)  # hand the GIL back to the loop between small batches

    def _drain(self, max_items: int) -> int:
        q, w, n = self._q, self._w, 0
        while n < max_items and q:
            item = q.popleft()
            n += 1
            if isinstance(item, bytes):
                t = int.from_bytes(item[:8], "little", signed=True)  # t_ns is the first field
                w.add_message(self._cyc, log_time=max(t, 0), publish_time=max(t, 0), data=item,
                              sequence=self.written & 0xFFFFFFFF)
                self.written += 1
                self._last_t = t
                if self._chunk_t0 is None:
                    self._chunk_t0 = t
                elif t - self._chunk_t0 >= self._chunk_period_ns:
                    self._chunk_full()
            elif isinstance(item, dict):
                if item["t_ns"] is None:
                    item["t_ns"] = self._last_t
                data = json.dumps(item, default=json_default).encode()
                w.add_message(self._ev, log_time=max(item["t_ns"], 0), publish_time=max(item["t_ns"], 0), data=data)
                self.events_written += 1
                if item["kind"] == "demo_end":
                    self._chunk_full()  # a completed demonstration must survive a kill
            else:
                self._flush()
                w.add_metadata(*item)
        self._maybe_flush()
        return n

    def _maybe_flush(self) -> None:
        if self._wall_flush and time.monotonic_ns() - self._chunk_wall0 >= self._chunk_period_ns:
            self._chunk_full()

    def _chunk_full(self) -> None:
        """Close the chunk now, or (in the owner's slack) when :meth:`write_pending` has time."""
        if self._defer:
            self._flush_due = True
        else:
            self._flush()

    def _flush(self) -> None:
        if self._chunk_listeners:
            estimate, t0 = self.close_cost_ns, time.monotonic_ns()
        self._w.flush()  # closes the chunk and flushes Python's buffer to the OS
        self._flush_due = False
        self._chunk_t0 = None
        self._chunk_wall0 = time.monotonic_ns()
        if self._chunk_listeners:
            for fn in self._chunk_listeners:
                fn(t0, self._chunk_wall0, estimate)


class NullRecorder:
    """A recorder that keeps nothing (benchmarks, dry runs); same methods as SessionWriter."""

    dropped = 0
    written = 0

    def put(self, record) -> bool:
        return True

    def event(self, kind: str, t_ns: int | None = None, **labels) -> None:
        pass

    def write_pending(self, until_ns: int) -> int:
        return 0

    def add_metadata(self, name: str, values: dict) -> None:
        pass

    def close(self, timeout: float | None = None) -> dict:
        return {"records": 0, "dropped": 0, "put": 0, "events": 0}


# --------------------------------------------------------------------------- reader


@dataclass
class Event:
    """One event: ``kind``, ``t_ns`` (loop clock) and its other fields in ``data``."""

    kind: str
    t_ns: int
    data: dict


@dataclass
class Demo:
    """One demonstration.

    ``labels``: demo_start labels updated by demo_end's (task, initial_position, fill_level,
    teacher_seed, success, ...).  ``start_ns`` / ``end_ns``: event times (``end_ns`` is the
    last record's time when the demonstration never ended).  ``complete``: a demo_end
    event was read.  ``records``: (T,) structured array of the file's cycle dtype.
    ``damaged``: some of its records were in a damaged part of the file and are missing.
    """

    index: int
    labels: dict
    start_ns: int
    end_ns: int
    complete: bool
    records: np.ndarray = field(repr=False)
    damaged: bool = False

    def __len__(self) -> int:
        return len(self.records)

    @property
    def t_ns(self) -> np.ndarray:
        return self.records["t_ns"]

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def array(self, *names: str) -> np.ndarray:
        """(T, D) float64 of the named fields side by side (a 6-vector field gives 6 columns)."""
        return field_array(self.records, *names)


def field_array(records: np.ndarray, *names: str) -> np.ndarray:
    """(T, D) float64 of the named fields of a structured record array."""
    if not names:
        raise ConfigError("name at least one cycle field, e.g. array('wrench_ext')")
    missing = [n for n in names if n not in records.dtype.names]
    if missing:
        raise SessionError(f"this session has no field(s) {', '.join(missing)}; it has {', '.join(records.dtype.names)}")
    cols = [np.asarray(records[n], dtype=np.float64).reshape(len(records), -1) for n in names]
    return np.concatenate(cols, axis=1) if len(cols) > 1 else np.ascontiguousarray(cols[0])


_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_DATA_END, _OP_METADATA = 15, 12
_RESYNC = re.compile(b"[\x02\x06\x0c\x0f]")  # footer, chunk, metadata, data end: where reading resumes


class SessionReader:
    """Read a session file written by :class:`SessionWriter`.

    Attributes: ``path``, ``metadata`` ({name: {key: value}}), ``version``, ``dtype``,
    ``records`` (all cycle records, (N,) structured), ``events`` (list of Event),
    ``demos`` (list of Demo, in index order), ``supervisor_events``, ``truncated`` (the file
    ends without its summary, e.g. the recording was killed), ``skipped`` (what was left out
    and why: damaged chunks, events that are not valid) and ``warnings``.

    Every intact chunk is read: one whose CRC fails (a flipped bit) or whose framing is
    broken is skipped, reading resumes at the next intact record, and the demonstrations that
    lost records there are marked ``damaged``.  A missing ``path`` whose ``.part`` a killed
    recording left is first renamed into place (:func:`recover_part`).

    ``max_records`` / ``max_events``: the most cycle records and events a file may hold
    (:data:`MAX_RECORDS`, :data:`MAX_EVENTS`); past them it is refused while it is read.

    Raises SessionError for a missing, empty or non-MCAP file, one with nothing readable, a
    cycle schema it cannot decode, more records or events than the bounds, or a format newer
    than this forcelfd.
    """

    def __init__(self, path, max_records: int = MAX_RECORDS, max_events: int = MAX_EVENTS):
        self.path = Path(path)
        self.max_records, self.max_events = int(max_records), int(max_events)
        self._n_messages = 0
        self._per_channel: collections.Counter = collections.Counter()
        self.metadata: dict[str, dict] = {}
        self.events: list[Event] = []
        self.warnings: list[str] = []
        self.skipped: list[str] = []
        self.truncated = False
        self.dtype: np.dtype | None = None
        if not os.path.lexists(self.path) and recover_part(self.path):
            self.warnings.append(f"{self.path} was recovered from {part_path(self.path).name}, "
                                 "the file of a recording that was killed")
        self._schemas: dict = {}
        self._channels: dict = {}
        self._messages: dict[int, list] = collections.defaultdict(list)  # channel id -> message bytes
        self._gaps: list[dict] = []  # per damaged part: messages per channel read before it
        self._summary: dict | None = None  # the summary section's schemas and channels, once past the data
        self._scan(self._map())
        self.records, cycle_id = self._decode()
        self._decode_events()
        self.version = self._format()
        if self.truncated:
            msg = (f"{self.path} is truncated (the recording did not close cleanly); "
                   f"read {len(self.records)} records and {len(self.events)} events up to the last complete chunk")
            self.warnings.append(msg)
            warnings.warn(msg, SessionTruncatedWarning, stacklevel=2)
        if self.skipped:
            msg = f"{self.path}: skipped {len(self.skipped)}: " + "; ".join(self.skipped[:3])
            self.warnings.append(msg)
            warnings.warn(msg, SessionDamagedWarning, stacklevel=2)
        self.demos = self._demos(self._gap_times(cycle_id))

    @property
    def supervisor_events(self) -> list[Event]:
        return [e for e in self.events if e.kind == "supervisor"]

    @property
    def summary(self) -> dict:
        """The writer's closing counts (records, dropped, put, events); {} when truncated."""
        return self.metadata.get(META_SUMMARY, {})

    def array(self, *names: str) -> np.ndarray:
        """(N, D) float64 of the named fields over all records."""
        return field_array(self.records, *names)

    # -- scanning ---------------------------------------------------------------------
    def _map(self):
        """The file's bytes (memory-mapped); a FIFO or device is refused without blocking."""
        import mmap
        import stat

        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError as err:
            raise SessionError(f"cannot open session file {self.path}: {err.strerror}") from err
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise SessionError(f"{self.path} is {file_kind(st.st_mode)}: not a session file")
            if st.st_size == 0:
                raise SessionError(f"{self.path} is empty: not a session file")
            try:
                return mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
            except (OSError, ValueError) as err:
                raise SessionError(f"cannot read session file {self.path}: {err}") from err
        finally:
            os.close(fd)

    def _scan(self, buf) -> None:
        """Every top-level record in file order; damage is skipped (:attr:`skipped`)."""
        size = len(buf)
        try:
            if buf[:8] != _MAGIC:
                raise SessionError(f"{self.path} is not a session file (MCAP)")
            pos, footer = 8, False
            while pos < size:
                frame = _frame(buf, pos)
                if frame is None:
                    nxt = _resync(buf, pos + 1)
                    if nxt is None:  # a record cut off at the end: the recording was killed
                        break
                    self._damaged(f"bytes {pos}-{nxt} (broken record framing)")
                    pos = nxt
                    continue
                op, start, end = frame
                if op == _OP_FOOTER:
                    footer = True
                    if end - start >= 20:
                        self._summary_checked(buf, pos, start)
                    break
                if op == _OP_DATA_END:
                    self._summary = {}  # what follows repeats definitions: kept apart until its CRC is checked
                # where the record's own fields say it ends: a length field that grew by a
                # flipped bit would otherwise skip the intact records after it
                pos = start + self._record(op, buf[start:end], pos)
        finally:
            buf.close()
        for key, rec in (self._summary or {}).items():  # a summary without a footer: unverified, better than none
            (self._schemas if key[0] == _OP_SCHEMA else self._channels).setdefault(key[1], rec)
        if not (self._schemas or self.metadata or self._messages):
            raise SessionError(f"{self.path} is corrupt: no readable record" if self.skipped
                               else f"{self.path} is not a session file: it holds no session record")
        self.truncated = not footer or META_SUMMARY not in self.metadata

    def _summary_checked(self, buf, pos: int, start: int) -> None:
        """Drop the summary's definitions when the footer's CRC says the summary is damaged."""
        summary_start, _, crc = struct.unpack_from("<QQI", buf, start)
        if crc and 0 < summary_start <= pos and zlib.crc32(buf[summary_start:start + 16]) != crc:
            self.skipped.append(f"the summary section (bytes {summary_start}-{pos}): CRC mismatch, not used")
            self._summary = {}

    def _damaged(self, what: str) -> None:
        self.skipped.append(what)
        self._gaps.append({cid: len(m) for cid, m in self._messages.items()})

    def _record(self, op: int, content: bytes, pos: int) -> int:
        """Take one top-level record; returns how many bytes of ``content`` it used."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Chunk, Metadata, Schema

        stream = ReadDataStream(io.BytesIO(content))
        try:
            if op == _OP_CHUNK:
                self._chunk(Chunk.read(stream), pos)
            elif op == _OP_METADATA:
                m = Metadata.read(stream)
                self.metadata[m.name] = {k: _json_value(v) for k, v in m.metadata.items()}
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                rec = (Schema if op == _OP_SCHEMA else Channel).read(stream)
                if self._summary is not None:
                    self._summary[(op, rec.id)] = rec
                else:
                    (self._schemas if op == _OP_SCHEMA else self._channels).setdefault(rec.id, rec)
            elif op == _OP_MESSAGE:
                cid, data = _message(content, 0, len(content))
                self._count(1, (cid,))
                self._messages[cid].append(data)
            else:  # indexes, statistics, attachments: not needed
                return len(content)
        except _parse_errors() as err:
            self._damaged(f"record at byte {pos} ({_reason(err)})")
            return len(content)
        except _Damaged as err:
            self._damaged(f"chunk at byte {pos} ({err})")
        return stream.count if 0 < stream.count < len(content) else len(content)

    def _chunk(self, chunk, pos: int) -> None:
        """A chunk's records, all or none (CRC-checked; bounded before decompressing)."""
        data = _inflate(chunk)
        schemas, channels, messages = [], [], []
        p, n = 0, len(data)
        room = self.max_records + self.max_events - self._n_messages
        while p < n:
            if p + 9 > n:
                raise _Damaged("records do not add up")
            op, length = struct.unpack_from("<BQ", data, p)
            s, e = p + 9, p + 9 + length
            if e > n:
                raise _Damaged("records do not add up")
            if op == _OP_MESSAGE:
                messages.append(_message(data, s, e))
                if len(messages) > room:  # inside the chunk: a chunk may hold millions of tiny ones
                    self._count(len(messages), ())
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                from mcap.data_stream import ReadDataStream
                from mcap.records import Channel, Schema

                rec = (Schema if op == _OP_SCHEMA else Channel).read(ReadDataStream(io.BytesIO(data[s:e])))
                (schemas if op == _OP_SCHEMA else channels).append(rec)
            p = e
        for s in schemas:
            self._schemas.setdefault(s.id, s)
        for c in channels:
            self._channels.setdefault(c.id, c)
        self._count(len(messages), (cid for cid, _ in messages))
        for cid, m in messages:
            self._messages[cid].append(m)

    def _count(self, n: int, cids) -> None:
        """Refuse the file once it holds more messages than the records and events it may, or
        more on the event channel than the events (``cids``: the new messages' channels)."""
        self._n_messages += n
        if self._n_messages > self.max_records + self.max_events:
            raise SessionError(f"{self.path} holds more than {self.max_records + self.max_events} messages "
                               f"(at most {self.max_records} cycle records and {self.max_events} events); "
                               "not a forcelfd session, or one too long to read at once")
        self._per_channel.update(cids)
        events = self._channel_id(EVENT_TOPIC)
        if events is not None:
            self._bounded("events", self._per_channel[events], self.max_events)

    def _bounded(self, what: str, n: int, limit: int) -> None:
        if n > limit:
            raise SessionError(f"{self.path} holds more than {limit} {what}, the most a session may have; "
                               "not a forcelfd session, or one too long to read at once")

    # -- decoding ---------------------------------------------------------------------
    def _channel_id(self, topic: str) -> int | None:
        return next((cid for cid, c in sorted(self._channels.items()) if c.topic == topic), None)

    def _decode(self) -> tuple[np.ndarray, int | None]:
        orphans = sum(len(m) for cid, m in self._messages.items() if cid not in self._channels)
        if orphans:
            self.skipped.append(f"{orphans} messages whose channel was in a damaged part")
        cid = self._channel_id(CYCLE_TOPIC)
        if cid is None:
            return np.zeros(0, dtype=CYCLE_DTYPE), None
        schema = self._schemas.get(self._channels[cid].schema_id)
        if schema is None:
            raise SessionError(f"{self.path}: the cycle schema is missing (damaged); the records cannot be decoded")
        try:
            text = schema.data.decode()
        except UnicodeDecodeError as err:
            raise SessionError(f"{self.path}: the cycle schema is not text: {err}") from err
        self.dtype = dtype = parse_cycle_schema(text)
        for name in ("t_ns", "demo"):
            if name not in dtype.names or dtype[name].kind not in "iu" or dtype[name].shape:
                raise SessionError(f"{self.path}: the cycle schema has no integer field {name}; "
                                   "this file was not written by forcelfd")
        datas = self._messages.get(cid, [])
        self._bounded("cycle records", len(datas), self.max_records)
        fits = np.array([len(d) == dtype.itemsize for d in datas], dtype=bool)
        if not fits.all():
            self.skipped.append(f"{int((~fits).sum())} cycle messages not of the schema's {dtype.itemsize} bytes")
            datas = [d for d, ok in zip(datas, fits) if ok]
        self._kept = np.concatenate([[0], np.cumsum(fits)])  # messages read -> records kept
        return np.frombuffer(b"".join(datas), dtype=dtype), cid

    def _decode_events(self) -> None:
        cid = self._channel_id(EVENT_TOPIC)
        bad, first = 0, ""
        self._bounded("events", len(self._messages.get(cid, [])) if cid is not None else 0, self.max_events)
        for data in self._messages.get(cid, []) if cid is not None else ():
            try:
                d = json.loads(data)
                kind, t_ns = d.pop("kind"), d.pop("t_ns")
                if not isinstance(kind, str) or not _is_int(t_ns):
                    raise ValueError("kind must be text and t_ns an integer")
                self.events.append(Event(kind, t_ns, d))
            except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as err:
                bad += 1
                first = first or _reason(err)
        if bad:
            self.skipped.append(f"{bad} events that are not JSON objects with kind and t_ns ({first})")

    def _format(self) -> int:
        version = self.metadata.get(META_SESSION, {}).get("format", 0)
        if not _is_int(version) or version < 0:
            raise SessionError(f"{self.path}: its session format {_short(version)} is not a version number")
        if version > FORMAT_VERSION:
            raise SessionError(f"{self.path} has session format {version}; this forcelfd reads up to "
                               f"{FORMAT_VERSION}: upgrade forcelfd")
        return version

    def _gap_times(self, cycle_id) -> list[tuple[int, int]]:
        """(t before, t after) of each damaged part: the record times around the records it lost."""
        t = self.records["t_ns"] if len(self.records) else np.zeros(0, np.int64)
        out = []
        for gap in self._gaps:
            k = int(self._kept[gap.get(cycle_id, 0)]) if cycle_id is not None else 0
            out.append((int(t[k - 1]) if k > 0 else -(1 << 63), int(t[k]) if k < len(t) else 1 << 63))
        return out

    def _demos(self, gaps) -> list[Demo]:
        starts, ends = {}, {}
        lo, hi = (np.iinfo(self.records.dtype["demo"]).min, np.iinfo(self.records.dtype["demo"]).max)
        bad = 0
        for e in self.events:
            if e.kind in ("demo_start", "demo_end"):
                idx = e.data.get("demo")
                if not _is_int(idx) or not lo <= idx <= hi:
                    bad += 1
                    continue
                (starts if e.kind == "demo_start" else ends)[idx] = e
        if bad:
            self.skipped.append(f"{bad} demo_start/demo_end events without an integer demo index")
        demo_col = self.records["demo"]
        demos = []
        for idx in sorted(starts):
            s, e = starts[idx], ends.get(idx)
            recs = self.records[demo_col == idx]
            labels = {k: v for k, v in s.data.items() if k != "demo"}
            if e is not None:
                labels.update({k: v for k, v in e.data.items() if k != "demo"})
            end_ns = e.t_ns if e is not None else (int(recs["t_ns"][-1]) if len(recs) else s.t_ns)
            damaged = any(s.t_ns <= after and end_ns >= before for before, after in gaps)
            demos.append(Demo(idx, labels, s.t_ns, end_ns, e is not None, recs, damaged))
        return demos


class SessionTruncatedWarning(UserWarning):
    """The session file ends early; everything up to its last complete chunk was read."""


class SessionDamagedWarning(SessionTruncatedWarning):
    """Parts of the session file are damaged; every intact chunk around them was read."""


def _parse_errors() -> tuple:
    """What mcap's record parsers raise on bytes that are not a record (evaluated only when
    one is raised: mcap is imported lazily)."""
    from mcap.exceptions import McapError

    return McapError, ValueError, struct.error, EOFError, OverflowError, IndexError


class _Damaged(Exception):
    """A chunk that cannot be used (internal: becomes a line of ``SessionReader.skipped``)."""


def _reason(err: BaseException) -> str:
    from mcap.exceptions import EndOfFile

    if isinstance(err, (EndOfFile, EOFError, struct.error)):
        return "cut short"
    return _short(str(err) or type(err).__name__)


def _short(value, n: int = 80) -> str:
    text = value if isinstance(value, str) else repr(value)
    text = " ".join(text.split())
    return text if len(text) <= n else text[: n - 3] + "..."


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _frame(buf, pos: int):
    """(opcode, content start, content end) of the record at ``pos``, or None when it cannot
    be one: cut off by the end of the file, or an opcode MCAP does not define."""
    if pos + 9 > len(buf):
        return None
    op, length = struct.unpack_from("<BQ", buf, pos)
    end = pos + 9 + length
    if not 1 <= op <= 15 or end > len(buf):
        return None
    return op, pos + 9, end


def _resync(buf, start: int) -> int | None:
    """The next offset from ``start`` where an intact record plausibly begins (a chunk whose
    header adds up, a metadata record that parses exactly, the data end or the footer, each
    followed by another record or the end of the file), or None."""
    size = len(buf)
    for m in _RESYNC.finditer(buf, start):
        p = m.start()
        f = _frame(buf, p)
        if f is None:
            continue
        op, s, e = f
        if not (e == size or _frame(buf, e) is not None):
            continue
        if op == _OP_FOOTER:
            ok = e - s == 20 and buf[e:e + 8] == _MAGIC
        elif op == _OP_DATA_END:
            ok = e - s == 4
        elif op == _OP_CHUNK:
            ok = _chunk_header_adds_up(buf, s, e)
        else:
            ok = _metadata_parses(buf[s:e])
        if ok:
            return p
    return None


def _chunk_header_adds_up(buf, s: int, e: int) -> bool:
    if e - s < 40:
        return False
    (clen,) = struct.unpack_from("<I", buf, s + 28)
    if clen > 4 or s + 32 + clen + 8 > e or bytes(buf[s + 32:s + 32 + clen]) not in (b"", b"zstd", b"lz4"):
        return False
    (dlen,) = struct.unpack_from("<Q", buf, s + 32 + clen)
    return s + 32 + clen + 8 + dlen == e


def _metadata_parses(content: bytes) -> bool:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Metadata

    stream = ReadDataStream(io.BytesIO(content))
    try:
        Metadata.read(stream)
    except _parse_errors():
        return False
    return stream.count == len(content)


def _message(data: bytes, s: int, e: int) -> tuple[int, bytes]:
    """(channel id, payload) of a Message record's content ``data[s:e]`` (channel u16,
    sequence u32, log and publish times u64, then the payload)."""
    if e - s < 22:
        raise _Damaged("a message record is cut short")
    (cid,) = struct.unpack_from("<H", data, s)
    return cid, bytes(data[s + 22:e])


def _inflate(chunk) -> bytes:
    """A chunk's records, decompressed within the bounds (``MAX_CHUNK_BYTES``,
    ``MAX_CHUNK_RATIO``: refused before decompressing) and checked against its CRC."""
    n = chunk.uncompressed_size
    if n > MAX_CHUNK_BYTES or n > MAX_CHUNK_RATIO * len(chunk.data) + 4096:
        raise _Damaged(f"declares {n} bytes uncompressed from {len(chunk.data)}: over the reader's bounds "
                       f"({MAX_CHUNK_BYTES >> 20} MiB, {MAX_CHUNK_RATIO}:1), not decompressed")
    try:
        if chunk.compression == "zstd":
            import zstandard

            # read, not decompress(): that allocates the size the frame header claims
            data = zstandard.ZstdDecompressor().stream_reader(chunk.data).read(n + 1)
        elif chunk.compression == "lz4":
            import lz4.frame

            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=n + 1)
        elif chunk.compression == "":
            data = chunk.data
        else:
            raise _Damaged(f"unknown compression {_short(chunk.compression, 20)!r}")
    except _Damaged:
        raise
    except Exception as err:  # noqa: BLE001 - zstandard and lz4 raise their own types on bad data
        raise _Damaged(f"does not decompress: {_short(str(err), 60)}") from err
    if len(data) != n:
        raise _Damaged(f"decompresses to {len(data)}{'+' if len(data) > n else ''} bytes, not the {n} it declares")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Damaged("CRC mismatch: its records are lost")
    return data


def _json_value(s: str):
    try:
        return json.loads(s)
    except (ValueError, RecursionError):
        return s


__all__ = [
    "CYCLE_DTYPE",
    "CYCLE_FIELDS",
    "CYCLE_SCHEMA",
    "FORMAT_VERSION",
    "MAX_CHUNK_BYTES",
    "MAX_CHUNK_RATIO",
    "MAX_EVENTS",
    "MAX_RECORDS",
    "PART_SUFFIX",
    "Demo",
    "Event",
    "NullRecorder",
    "OutputFile",
    "SessionDamagedWarning",
    "SessionReader",
    "SessionTruncatedWarning",
    "SessionWriter",
    "cycle_fields",
    "field_array",
    "is_locked",
    "new_record",
    "parse_cycle_schema",
    "part_path",
    "recover_part",
]
