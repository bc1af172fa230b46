"""Session files: exact round trip, the ROS 1 layout checked by an independent decoder,
events and labels, truncated and corrupt files, a real SIGKILL, a slow disk."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import threading
import warnings

import numpy as np
import pytest

from forcelfd.errors import ConfigError, DataError, SessionError
from forcelfd.session import (
    CYCLE_DTYPE,
    CYCLE_FIELDS,
    FORCE_CLOSE_PERIODS,
    SessionDamagedWarning,
    SessionReader,
    SessionTruncatedWarning,
    SessionWriter,
    new_record,
    parse_cycle_schema,
    part_path,
)

MS = 1_000_000


def random_records(n: int, seed: int) -> np.ndarray:
    """n records with every field random (integers for the integer fields)."""
    rng = np.random.default_rng(seed)
    recs = new_record(n)
    for name in CYCLE_DTYPE.names:
        a = recs[name]
        if a.dtype.kind == "f":
            recs[name] = rng.normal(size=a.shape) * 10
        else:
            recs[name] = rng.integers(0, 200, size=a.shape).astype(a.dtype)
    recs["t_ns"] = np.arange(n) * MS
    recs["cycle"] = np.arange(n)
    recs["demo"] = -1
    return recs


def write_demos(path, recs, demos, **kw):
    """Write recs; demos = [(index, first, last_exclusive, start_labels, end_labels or None)]."""
    for idx, a, b, _, _ in demos:
        recs["demo"][a:b] = idx
    marks = {}
    for idx, a, b, start, end in demos:
        marks.setdefault(a, []).append(("demo_start", idx, start))
        if end is not None:
            marks.setdefault(b, []).append(("demo_end", idx, end))
    w = SessionWriter(path, {"task": {"name": "ball-in-box", "positions": list(range(1, 11))}}, **kw)
    for i, r in enumerate(recs):
        for kind, idx, labels in marks.get(i, ()):
            w.event(kind, t_ns=int(r["t_ns"]), demo=idx, **labels)
        w.put(r)
    return w.close()


@pytest.fixture
def session(tmp_path):
    recs = random_records(3000, seed=1)
    demos = [
        (0, 100, 1100, {"task": "ball-in-box", "initial_position": 3, "teacher_seed": 11}, {"success": True}),
        (1, 1300, 2400, {"task": "ball-in-box", "initial_position": 7, "teacher_seed": 12}, {"success": False}),
        (2, 2600, 3000, {"task": "ball-in-box", "initial_position": 1, "teacher_seed": 13}, None),
    ]
    path = tmp_path / "s.mcap"
    summary = write_demos(path, recs, demos, chunk_period_ns=100 * MS)
    return path, recs, summary


def test_round_trip_is_exact(session):
    path, recs, summary = session
    assert summary == {"records": 3000, "dropped": 0, "put": 3000, "events": 5}
    r = SessionReader(path)
    assert not r.truncated and r.warnings == []
    assert r.dtype == CYCLE_DTYPE
    assert r.records.tobytes() == recs.tobytes()
    assert r.metadata["task"] == {"name": "ball-in-box", "positions": list(range(1, 11))}
    assert r.summary["records"] == 3000 and r.summary["dropped"] == 0
    assert r.version == 1


def test_demos_carry_their_labels_and_records(session):
    path, recs, _ = session
    r = SessionReader(path)
    assert [d.index for d in r.demos] == [0, 1, 2]
    d0, d1, d2 = r.demos
    assert d0.labels == {"task": "ball-in-box", "initial_position": 3, "teacher_seed": 11, "success": True}
    assert d1.labels["success"] is False and d1.labels["initial_position"] == 7
    assert "success" not in d2.labels and not d2.complete and d0.complete
    assert (d0.start_ns, d0.end_ns) == (100 * MS, 1100 * MS)
    assert d0.duration_s == pytest.approx(1.0)
    assert len(d0) == 1000 and len(d1) == 1100 and len(d2) == 400
    assert d2.end_ns == 2999 * MS  # no demo_end: the last record
    np.testing.assert_array_equal(d1.array("wrench_ext"), recs["wrench_ext"][1300:2400])
    both = d0.array("wrench_ext", "q")
    assert both.shape == (1000, 12) and both.dtype == np.float64
    np.testing.assert_array_equal(both[:, 6:], recs["q"][100:1100])
    assert d0.array("demo").shape == (1000, 1)


def test_ros1_layout_matches_an_independent_decoder(session):
    """mcap-ros1-support (genpy) decodes our /cycle messages from the schema in the file."""
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    path, recs, _ = session
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/cycle"])][:50]
    for i, msg in enumerate(decoded):
        for name, _, count, _ in CYCLE_FIELDS:
            ours = recs[i][name]
            theirs = getattr(msg, name)
            if count > 1:
                np.testing.assert_array_equal(np.asarray(theirs, dtype=float), ours)
            else:
                assert theirs == ours, name


def test_without_message_indexes_every_reader_finds_every_message(tmp_path):
    """``message_index=False`` (the wall-clock slack writer): the file has chunk indexes but no
    message index records; our reader and mcap's own indexed reader read every record and event
    exactly, in order."""
    from mcap.reader import make_reader
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader

    recs = random_records(1500, seed=3)
    demos = [(0, 100, 900, {"task": "ball-in-box", "initial_position": 2}, {"success": True})]
    lean, full = tmp_path / "lean.mcap", tmp_path / "full.mcap"
    for path, index in ((lean, False), (full, True)):
        write_demos(path, recs.copy(), demos, chunk_period_ns=100 * MS, compression="lz4", message_index=index)
    counts = {}
    for path in (lean, full):
        with open(path, "rb") as f:
            counts[path] = sum(isinstance(r, MessageIndex) for r in StreamReader(f, skip_magic=False).records)
    assert counts[lean] == 0 and counts[full] > 0
    a, b = SessionReader(lean), SessionReader(full)
    assert not a.truncated and a.records.tobytes() == b.records.tobytes()
    assert [(e.kind, e.t_ns, e.data) for e in a.events] == [(e.kind, e.t_ns, e.data) for e in b.events]
    assert a.demos[0].labels == {"task": "ball-in-box", "initial_position": 2, "success": True}
    with open(lean, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) >= 15
        cycles = [(m.log_time, m.data) for _, _, m in reader.iter_messages(topics=["/cycle"])]
    assert [t for t, _ in cycles] == recs["t_ns"].tolist()
    assert b"".join(d for _, d in cycles) == b.records.tobytes()


def test_byte_layout_by_hand():
    """Packed little-endian, fields in declaration order, arrays without length prefix."""
    r = new_record()
    r["t_ns"], r["cycle"], r["skipped"], r["ft_stale"] = -5, 7, 3, 1
    r["wrench_raw"] = [1, 2, 3, 4, 5, 6]
    r["demo"] = -1
    r["t_force_ns"] = 123_456
    b = r.tobytes()
    assert struct.unpack_from("<q", b, 0) == (-5,)
    assert struct.unpack_from("<q", b, 8) == (7,)
    off = 6 * 8  # six int64 before 'skipped'
    assert struct.unpack_from("<I", b, off) == (3,)
    off += 4 + 8  # skipped, ft_t_ns
    assert b[off] == 1  # ft_stale: one byte, no padding after it
    off += 1 + 4 + 6 * 8  # ft_status, gauges
    assert struct.unpack_from("<6d", b, off) == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert struct.unpack_from("<i", b, len(b) - 12) == (-1,)  # demo, then the appended t_force_ns
    assert struct.unpack_from("<q", b, len(b) - 8) == (123_456,)
    assert len(b) == CYCLE_DTYPE.itemsize == sum(
        {"int64": 8, "uint32": 4, "uint8": 1, "int32": 4, "float64": 8}[t] * c for _, t, c, _ in CYCLE_FIELDS)


def test_schema_text_round_trips_to_the_dtype():
    from forcelfd.session import CYCLE_SCHEMA

    assert parse_cycle_schema(CYCLE_SCHEMA) == CYCLE_DTYPE
    with pytest.raises(SessionError, match="fixed-size primitive"):
        parse_cycle_schema("string name\n")


def test_older_layout_reads_by_name(tmp_path):
    """A file written with fewer fields (an older version) still reads; a missing field says so."""
    fields = tuple(f for f in CYCLE_FIELDS if f[0] not in ("payload", "dq_cmd"))
    old = np.zeros(10, dtype=np.dtype([(n, CYCLE_DTYPE.fields[n][0]) for n, *_ in fields]))
    old["t_ns"] = np.arange(10) * MS
    old["q"] = np.arange(60).reshape(10, 6)
    w = SessionWriter(tmp_path / "old.mcap", fields=fields)
    for r in old:
        w.put(r)
    w.close()
    r = SessionReader(tmp_path / "old.mcap")
    np.testing.assert_array_equal(r.array("q"), old["q"])
    with pytest.raises(SessionError, match="no field.*dq_cmd"):
        r.array("dq_cmd")
    from forcelfd.commands.inspect import summarize

    assert summarize(r)["force_path_us"]  # this layout has t_force_ns
    older = tuple(f for f in fields if f[0] != "t_force_ns")  # a file from before the field
    w = SessionWriter(tmp_path / "older.mcap", fields=older)
    for rec in np.zeros(10, dtype=np.dtype([(n, CYCLE_DTYPE.fields[n][0]) for n, *_ in older])):
        w.put(rec)
    w.close()
    info = summarize(SessionReader(tmp_path / "older.mcap"))
    assert info["force_path_us"] == {} and info["records"] == 10


def _truncated_read(path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = SessionReader(path)
    assert any(issubclass(c.category, SessionTruncatedWarning) for c in caught)
    return r


@pytest.mark.parametrize("fraction", [0.3, 0.55, 0.97])
def test_truncated_file_reads_an_exact_prefix_with_a_warning(session, tmp_path, fraction):
    path, recs, _ = session
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])  # cuts a chunk in half, no summary
    r = _truncated_read(cut)
    assert r.truncated and "truncated" in r.warnings[0]
    n = len(r.records)
    assert 0 < n < 3000
    assert r.records.tobytes() == recs[:n].tobytes()
    # chunks hold 100 ms of records: at most one chunk (plus the one cut) is lost
    assert n >= int(3000 * fraction) - 250
    # a completed demonstration is there whole or not at all
    for d in r.demos:
        if d.complete:
            assert len(d) == {0: 1000, 1: 1100}[d.index]


def test_summary_missing_is_truncated(session, tmp_path):
    path, recs, _ = session
    data = path.read_bytes()
    # drop the footer and magic only: every record is there, the file was not closed
    cut = tmp_path / "nofoot.mcap"
    cut.write_bytes(data[:-40])
    r = _truncated_read(cut)
    assert r.records.tobytes() == recs.tobytes()


def test_corrupt_and_foreign_files_raise_one_clear_line(session, tmp_path):
    path, _, _ = session
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all" * 20)
    with pytest.raises(SessionError, match="not a session file"):
        SessionReader(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(SessionError, match="empty"):
        SessionReader(empty)
    with pytest.raises(SessionError, match="cannot open"):
        SessionReader(tmp_path / "missing.mcap")
    data = bytearray(path.read_bytes())
    mid = len(data) // 3
    data[mid : mid + 64] = bytes(64)  # damage inside a chunk, far from the end
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(data))
    with pytest.warns(SessionDamagedWarning):
        r = SessionReader(flipped)  # that chunk is skipped, every other one read
    assert len(r.skipped) == 1 and "chunk at byte" in r.skipped[0] and not r.truncated
    assert 0 < len(r.records) < 3000


def test_cli_inspect(session, tmp_path):
    path, _, _ = session
    out = _cli("inspect", str(path), "--json")
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert info["records"] == 3000 and info["truncated"] is False
    assert info["rate_hz"] == pytest.approx(1000.0)
    assert info["dropped_by_writer"] == 0 and info["missing_cycles"] == 0
    assert [d["records"] for d in info["demos"]] == [1000, 1100, 400]
    assert info["demos"][0]["labels"]["initial_position"] == 3
    t_force_us = SessionReader(path).records["t_force_ns"] / 1e3
    assert info["force_path_us"]["max"] == pytest.approx(t_force_us.max(), abs=0.051)
    assert info["force_path_us"]["p50"] == pytest.approx(np.percentile(t_force_us, 50), abs=0.051)
    assert info["teleop_step"] is None  # written without the loop's teleop metadata
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    cut = _cli("inspect", str(tmp_path / "cut.mcap"))
    assert cut.returncode == 0 and "warning" in cut.stderr and "TRUNCATED" in cut.stdout
    (tmp_path / "bad.mcap").write_bytes(b"\x00" * 100)
    bad = _cli("inspect", str(tmp_path / "bad.mcap"))
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "forcelfd", *args], capture_output=True, text=True, timeout=60)


class BlockingFile:
    """A binary file whose writes wait until ``release`` is set (a disk that stalls)."""

    def __init__(self, path):
        self._f = open(path, "wb")
        self.release = threading.Event()

    def write(self, b):
        self.release.wait()
        return self._f.write(b)

    def tell(self):
        return self._f.tell()

    def flush(self):
        self._f.flush()

    def close(self):
        self._f.close()


def test_stalled_disk_never_blocks_put_and_counts_drops(tmp_path):
    """The writer thread is stuck in its first write; put() must still return every time."""
    f = BlockingFile(tmp_path / "slow.mcap")
    w = SessionWriter(f, queue_size=500)
    recs = random_records(2000, seed=2)
    accepted = [w.put(r) for r in recs]  # would hang here if put() waited for the disk
    assert sum(accepted) == 500 and w.dropped == 1500 and accepted[:500] == [True] * 500
    f.release.set()
    summary = w.close()
    f.close()
    assert summary["records"] == 500 and summary["dropped"] == 1500
    r = SessionReader(tmp_path / "slow.mcap")
    assert r.records.tobytes() == recs[:500].tobytes()
    assert r.summary["dropped"] == 1500


def test_blocking_mode_loses_nothing_on_a_slow_disk(tmp_path):
    class SlowFile(BlockingFile):
        def write(self, b):
            threading.Event().wait(0.002)
            return self._f.write(b)

    f = SlowFile(tmp_path / "slow.mcap")
    w = SessionWriter(f, queue_size=16, block=True, chunk_period_ns=20 * MS)
    recs = random_records(800, seed=3)
    for r in recs:
        w.put(r)
    assert w.close()["dropped"] == 0
    f.close()
    assert SessionReader(tmp_path / "slow.mcap").records.tobytes() == recs.tobytes()


def test_wrong_record_is_a_clear_error(tmp_path):
    w = SessionWriter(tmp_path / "x.mcap")
    with pytest.raises(DataError, match="new_record"):
        w.put(np.zeros(3))
    w.close()


CHILD = r"""
import sys, time
import numpy as np
from forcelfd.session import SessionWriter
sys.path.insert(0, sys.argv[2])
from test_session import kill_records
recs = kill_records()
w = SessionWriter(sys.argv[1])
t0 = time.monotonic()
for i, r in enumerate(recs):
    if i in (0, 1000, 2000):
        w.event("demo_start", t_ns=int(r["t_ns"]), demo=i // 1000, initial_position=i // 1000 + 1)
    if i in (900, 1900):
        w.event("demo_end", t_ns=int(r["t_ns"]), demo=i // 1000, success=True)
    w.put(r)
    if i % 50 == 49:
        print(i, flush=True)
        time.sleep(max(0.0, t0 + (i + 1) / 1000 - time.monotonic()))  # 1 kHz on the wall clock
"""


def kill_records() -> np.ndarray:
    recs = random_records(60_000, seed=4)
    for k, (a, b) in enumerate([(0, 900), (1000, 1900), (2000, 60_000)]):
        recs["demo"][a:b] = k
    return recs


def test_sigkill_leaves_completed_demos_and_all_but_the_last_second(tmp_path):
    recs = kill_records()
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), os.path.dirname(__file__)],
                            stdout=subprocess.PIPE, text=True, env=env)
    last = -1
    for line in proc.stdout:
        last = int(line)
        if last >= 3500:  # 1.5 s into the third demonstration
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    r = _truncated_read(path)
    assert r.truncated
    d0, d1, d2 = r.demos
    assert d0.complete and d1.complete and not d2.complete
    assert d0.records.tobytes() == recs[0:900].tobytes()
    assert d1.records.tobytes() == recs[1000:1900].tobytes()
    n = len(r.records)
    assert r.records.tobytes() == recs[:n].tobytes()
    assert n - 1 >= last - 1000, f"lost {last - n + 1} records (> 1 s) at the kill"


def test_writer_without_thread_writes_in_the_owners_time_budget_and_loses_nothing(tmp_path):
    """thread=False (the wall-clock loop): nothing is written until write_pending, which stops
    at its deadline; close writes the rest; the file is the same records and events."""
    import time

    recs = random_records(1200, seed=5)
    recs["demo"] = 0
    path = tmp_path / "slack.mcap"
    w = SessionWriter(path, thread=False, chunk_period_ns=100 * MS)
    assert all(t.name != "session-writer" for t in threading.enumerate())
    w.event("demo_start", t_ns=0, demo=0)
    for r in recs[:600]:
        w.put(r)
    assert w.written == 0 and w.write_pending(time.monotonic_ns() - 1) == 0  # a past deadline: nothing
    w.write_pending(time.monotonic_ns() + 10**9)
    assert w.written == 600 and w.events_written == 1
    for r in recs[600:]:
        w.put(r)
    w.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=0, success=True)
    summary = w.close()
    assert summary == {"records": 1200, "dropped": 0, "put": 1200, "events": 2}
    r = SessionReader(path)
    assert r.records.tobytes() == recs.tobytes() and not r.truncated
    assert r.demos[0].complete and len(r.demos[0]) == 1200


def test_writer_without_thread_loses_nothing_when_the_loop_never_has_slack(tmp_path):
    """A loop that is late for a long stretch calls write_pending with its deadline already
    past: once the queue is half full one batch per call is written anyway, so the queue never
    overflows and every record reaches the file (bench loop at load 3 dropped 7 % before)."""
    import time

    recs = random_records(3000, seed=6)
    recs["demo"] = 0
    path = tmp_path / "late.mcap"
    w = SessionWriter(path, thread=False, queue_size=64, chunk_period_ns=100 * MS)
    w.event("demo_start", t_ns=0, demo=0)
    peak = 0
    for r in recs:
        assert w.put(r)
        w.write_pending(time.monotonic_ns() - 1)  # no slack at all
        peak = max(peak, len(w._q))
    assert w.dropped == 0 and peak <= 64 // 2 + 2  # held near the half-way mark
    w.event("demo_end", t_ns=int(recs["t_ns"][-1]), demo=0, success=True)
    assert w.close() == {"records": 3000, "dropped": 0, "put": 3000, "events": 2}
    r = SessionReader(path)
    assert r.records.tobytes() == recs.tobytes() and len(r.demos[0]) == 3000


def test_writer_without_thread_closes_a_chunk_only_when_the_slack_has_time_for_it(tmp_path):
    """Closing a chunk (compression, the file write) takes longer than a batch of records: in the
    owner's slack it waits for a call whose ``close_by_ns`` leaves what recent closes took, and
    is forced once the chunk has been open FORCE_CLOSE_PERIODS times ``chunk_period_ns`` (a late
    loop then pays one cycle for it rather than losing the chunk's guarantee)."""
    import os
    import time

    recs = random_records(120, seed=7)
    path = tmp_path / "defer.mcap"
    w = SessionWriter(path, thread=False, chunk_period_ns=50 * MS, compression="lz4")
    live = part_path(path)  # where it is written until closed
    header = os.path.getsize(live)
    for r in recs[:60]:  # 60 ms of records: the chunk is due at the 51st
        w.put(r)
    w.write_pending(time.monotonic_ns() + 10**9)
    assert w.written == 60 and os.path.getsize(live) > header  # time enough: closed at once
    closed = os.path.getsize(live)
    for r in recs[60:]:
        w.put(r)
    w.write_pending(time.monotonic_ns() + 10**9)  # the next chunk is due within these
    assert w.written == 120 and os.path.getsize(live) > closed
    closed = os.path.getsize(live)
    w._close_costs.extend([5_000_000, 5_000_000])  # slow closes were seen: 5 ms
    assert w.close_cost_ns == 5_000_000
    for r in random_records(60, seed=8)[:60]:
        r["t_ns"] += 120 * MS
        w.put(r)
    # time for the records (a busy machine may take more than 1 ms for them), 1 ms for a close
    w.write_pending(time.monotonic_ns() + 10**9, close_by_ns=time.monotonic_ns() + 1_000_000)
    assert w._flush_due and os.path.getsize(live) == closed
    left = len(w._q)
    w.write_pending(time.monotonic_ns() + 1_000_000)
    assert len(w._q) == left and os.path.getsize(live) == closed  # waits for the close first
    now = time.monotonic_ns()
    w.write_pending(now - 1, close_by_ns=now + 10_000_000)  # no time for records, 10 ms for a close
    assert not w._flush_due and os.path.getsize(live) > closed and len(w._q) == left
    closed = os.path.getsize(live)
    w._close_costs.extend([5_000_000, 5_000_000])
    for r in random_records(60, seed=9)[:60]:
        r["t_ns"] += 180 * MS
        w.put(r)
    w.write_pending(time.monotonic_ns() + 10**9, close_by_ns=time.monotonic_ns() + 1_000_000)
    assert w._flush_due
    time.sleep(FORCE_CLOSE_PERIODS * 0.05 + 0.001)  # open that long: forced even with no time left
    w.write_pending(time.monotonic_ns() - 1)
    assert not w._flush_due and os.path.getsize(live) > closed
    assert w.close() == {"records": 240, "dropped": 0, "put": 240, "events": 0}
    assert len(SessionReader(path).records) == 240


def test_the_close_estimate_ignores_one_outlier(tmp_path):
    w = SessionWriter(tmp_path / "e.mcap", thread=False)
    w._close_costs.extend([300_000, 310_000, 3_000_000])
    assert w.close_cost_ns == 310_000  # the one interrupted close does not hold the next ones back
    w._close_costs.extend([400_000] * 8)
    assert w.close_cost_ns == 400_000 and len(w._close_costs) == 8  # the last 8 closes
    w.close()


def test_extra_cycle_fields_round_trip_and_bad_ones_are_refused(tmp_path):
    from forcelfd.session import cycle_fields

    fields = cycle_fields((("control", "int8", 1, "who"), ("confidence_a", "float32", 1, "c")))
    recs = new_record(5, fields=fields)
    recs["t_ns"] = np.arange(5) * 1_000_000
    recs["control"] = [1, 1, 2, 0, 0]
    recs["confidence_a"] = [np.nan, 0.5, 0.9, 1.0, 0.25]
    with SessionWriter(tmp_path / "x.mcap", block=True, fields=fields) as w:
        for r in recs:
            w.put(r)
    r = SessionReader(tmp_path / "x.mcap")
    assert list(r.records["control"]) == [1, 1, 2, 0, 0]
    assert np.array_equal(r.records["confidence_a"], recs["confidence_a"], equal_nan=True)
    assert r.records.dtype.names[: len(CYCLE_FIELDS)] == CYCLE_DTYPE.names
    for bad in ((("demo", "int8", 1, "twice"),), (("x y", "int8", 1, ""),), (("x", "float16", 1, ""),),
                (("x", "int8", 0, ""),)):
        with pytest.raises(ConfigError):
            cycle_fields(bad)
