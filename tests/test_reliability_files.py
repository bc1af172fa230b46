"""Files and data loss (issue 26): no command replaces a file unless --overwrite says so, and
never one of its inputs; session files are reserved at once, written as NAME.part and renamed
when closed; a write error stops the recording at once and keeps what reached the disk; the
reader recovers every intact chunk around a damaged one and is bounded in what a file can make
it allocate; crafted metadata and --seed values end in one line."""

from __future__ import annotations

import errno
import io
import os
import subprocess
import sys
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

from forcelfd.cli import SEED_MAX, COMMANDS, main
from forcelfd.dataset import DatasetConfig, load_sessions, session_files
from forcelfd.errors import ConfigError, SessionError
from forcelfd.session import (
    MAX_CHUNK_BYTES,
    OutputFile,
    SessionDamagedWarning,
    SessionReader,
    SessionWriter,
    new_record,
    is_locked,
    part_path,
)

MS = 1_000_000
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))


def small_records(n: int = 300) -> np.ndarray:
    """``n`` 1 kHz records: two ball-in-box demonstrations, records 20-139 and 160-279 of 300."""
    rng = np.random.default_rng(0)
    recs = new_record(n)
    recs["t_ns"] = np.arange(n) * MS
    recs["cycle"] = np.arange(n)
    recs["wrench_ext"] = rng.normal(size=(n, 6))
    recs["q"] = rng.normal(size=(n, 6)) * 0.01
    recs["demo"][20:140] = 0
    recs["demo"][160:280] = 1
    return recs


MARKS = {20: ("demo_start", 0, {"task": "ball-in-box", "initial_position": 1}), 140: ("demo_end", 0, {"success": True}),
         160: ("demo_start", 1, {"task": "ball-in-box", "initial_position": 2}), 280: ("demo_end", 1, {"success": True})}


def write_records(w: SessionWriter, recs: np.ndarray) -> None:
    for i, r in enumerate(recs):
        if i in MARKS:
            kind, demo, labels = MARKS[i]
            w.event(kind, t_ns=int(r["t_ns"]), demo=demo, **labels)
        w.put(r)


def small_session(path, n: int = 300, period_ms: int = 50) -> np.ndarray:
    """A real session of :func:`small_records` in chunks of ``period_ms`` (7 chunks of 300)."""
    recs = small_records(n)
    w = SessionWriter(path, {"task": {"name": "ball-in-box"}}, block=True, chunk_period_ns=period_ms * MS)
    write_records(w, recs)
    w.close()
    return recs


def synthetic_session(path, seed: int, n_demos: int = 3) -> Path:
    """Ball-in-box demonstrations of the learning benchmark's synthetic teacher, one after another."""
    from forcelfd.bench.learn import synthetic_ball_in_box
    from test_train import _write_session

    return _write_session(path, synthetic_ball_in_box(seed=seed, n_demos=n_demos, speed=1.0))


def crafted(path, metadata: dict, events: list[bytes], records: int = 10) -> Path:
    """A file another writer could have made: mcap's own writer, forcelfd's schema and channels,
    metadata values and event messages as raw text."""
    from mcap.writer import Writer

    from forcelfd.session import CYCLE_SCHEMA

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cyc = w.register_channel("/cycle", "ros1", w.register_schema("forcelfd/Cycle", "ros1msg", CYCLE_SCHEMA.encode()))
        ev = w.register_channel("/events", "json", w.register_schema("forcelfd.Event", "jsonschema", b"{}"))
        for name, values in metadata.items():
            w.add_metadata(name, values)
        for data in events:
            w.add_message(ev, log_time=0, publish_time=0, data=data)
        for r in new_record(records):
            w.add_message(cyc, log_time=0, publish_time=0, data=r.tobytes())
        w.finish()
    return path


def read(path) -> SessionReader:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SessionReader(path)


def chunks(path) -> list:
    """The chunk indexes of a cleanly closed file (offset, length, message times)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes


def cli(*args, cwd=None, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "forcelfd", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=ENV, timeout=timeout)


def one_line_error(p: subprocess.CompletedProcess, code: int, *words: str) -> None:
    assert p.returncode == code, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for w in words:
        assert w in lines[0], lines[0]


# --------------------------------------------------------------------------- 1. no overwrite


def test_train_never_writes_onto_a_session_it_reads_nor_over_a_policy(tmp_path):
    s = tmp_path / "s.mcap"
    small_session(s)
    before = s.read_bytes()
    for extra in ((), ("--overwrite",)):  # an input: refused whatever --overwrite says
        one_line_error(cli("train", s, "--out", s, *extra), 2, "s.mcap is one of this command's inputs")
        one_line_error(cli("train", tmp_path, "--out", s, *extra), 2, "inputs")  # read from the folder
    assert s.read_bytes() == before
    policy = tmp_path / "policy.json"
    policy.write_text("an earlier policy\n")
    one_line_error(cli("train", s, "--out", policy), 2, "policy.json exists", "--overwrite")
    (tmp_path / "p2_report").mkdir()
    (tmp_path / "p2_report" / "report.md").write_text("an earlier report\n")
    one_line_error(cli("train", s, "--out", tmp_path / "p2.json"), 2, "p2_report is a folder that holds files")
    assert policy.read_text() == "an earlier policy\n" and not (tmp_path / "p2.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p2_report", "policy.json", "s.mcap"]


def test_replay_keeps_the_payload_and_trial_sessions_already_in_its_folder(tmp_path):
    out = tmp_path / "replay"
    out.mkdir()
    (out / "payload.json").write_text("an earlier payload\n")
    one_line_error(cli("replay", "--controller", "hand-coded", "--trials", "1", "--out", out), 2,
                   "payload.json exists", "--overwrite")
    (out / "payload.json").unlink()
    trial = out / "hand-coded-p1-0.mcap"  # the name of its first trial
    trial.write_bytes(b"an earlier trial")
    one_line_error(cli("replay", "--controller", "hand-coded", "--trials", "1", "--out", out), 2,
                   "hand-coded-p1-0.mcap exists")
    assert trial.read_bytes() == b"an earlier trial" and sorted(p.name for p in out.iterdir()) == [trial.name]


def test_demo_needs_a_new_or_empty_folder(tmp_path):
    (tmp_path / "notes.txt").write_text("mine\n")
    one_line_error(cli("demo", "--out", tmp_path), 2, "holds files", "--overwrite")
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_teleop_never_records_over_its_payload_file(tmp_path):
    given = tmp_path / "box.mcap"  # a payload file, whatever its name
    assert cli("identify", "--out", given).returncode == 0
    before = given.read_bytes()
    one_line_error(cli("teleop", "--payload", given, "--out", given, "--overwrite"), 2, "inputs")
    assert given.read_bytes() == before


def test_an_output_under_a_file_names_the_file(tmp_path):
    """``--out notes.json`` where a folder is meant (teleop's sessions go inside it): the file
    in the way is named, nothing is written, and the file is kept (it said a killed writer's
    ``.part`` was there)."""
    given = tmp_path / "notes.json"
    given.write_text("mine\n")
    one_line_error(cli("teleop", "--demos", "1", "--out", given), 2, "notes.json is a file, not a folder")
    with pytest.raises(ConfigError, match="is a file, not a folder"):
        OutputFile(given / "deeper" / "x.mcap")
    assert given.read_text() == "mine\n" and [p.name for p in tmp_path.iterdir()] == ["notes.json"]


def test_identify_fails_at_once_while_another_writes_its_file(tmp_path):
    """The name is reserved when a command starts (NAME.part, locked), not when it writes."""
    out = tmp_path / "payload.json"
    running = OutputFile(out)  # another identify of the same file, still running
    try:
        p = cli("identify", "--out", out)
    finally:
        running.discard()
    one_line_error(p, 2, "being written by another process")
    assert list(tmp_path.iterdir()) == []


def test_two_teleops_of_one_file_the_second_fails_at_once_and_the_first_is_intact(tmp_path):
    out = tmp_path / "x.mcap"
    # twenty demonstrations (about 18 s of recording): the first still writes well past the 10 s
    # the second is allowed to take, also when a busy machine slows the second's start-up
    first = subprocess.Popen([sys.executable, "-m", "forcelfd", "teleop", "--demos", "20", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline = time.monotonic() + 60
        while not part_path(out).exists():  # the first has reserved the name
            assert first.poll() is None and time.monotonic() < deadline, "the first never reserved the name"
            time.sleep(0.05)
        t0 = time.monotonic()
        second = cli("teleop", "--demos", "1", "--out", out)
        took = time.monotonic() - t0
        assert first.poll() is None, "the second must fail while the first is still recording"
    except BaseException:
        first.kill()
        raise
    one_line_error(second, 2, "being written by another process")
    assert took < 10
    _, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    r = read(out)
    assert not r.truncated and not r.skipped and [d.complete for d in r.demos] == [True] * 20
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap"]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_seed_out_of_range_is_a_one_line_parse_error_on_every_command(command, capsys):
    for bad in ("-1", str(SEED_MAX + 1), "1.5"):
        with pytest.raises(SystemExit) as exit_:
            main([command, "--seed", bad])
        err = capsys.readouterr().err.strip().splitlines()
        assert exit_.value.code == 2 and len(err) == 1 and "--seed" in err[0] and bad in err[0], err


# --------------------------------------------------------------------------- 2. atomic session files


def test_a_session_is_written_as_part_and_renamed_when_closed(tmp_path):
    path = tmp_path / "s.mcap"
    w = SessionWriter(path, block=True)
    for r in new_record(600):
        w.put(r)
    assert part_path(path).exists() and not path.exists()  # no half file under the name
    with pytest.raises(ConfigError, match="being written by another process"):
        SessionWriter(path, block=True)
    w.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.mcap"] and len(read(path).records) == 600
    with pytest.raises(ConfigError, match="exists; choose another name or pass --overwrite"):
        SessionWriter(path, block=True)
    SessionWriter(path, block=True, overwrite=True).close()
    assert len(read(path).records) == 0


KILLED = r"""
import sys, time
sys.path.insert(0, sys.argv[2])
from test_reliability_files import small_records, write_records
from forcelfd.session import SessionWriter
w = SessionWriter(sys.argv[1], block=True, chunk_period_ns=50_000_000)
write_records(w, small_records())
print("written", flush=True)
time.sleep(60)
"""


def test_a_killed_recording_is_recovered_by_its_reader(tmp_path):
    """A recording killed (SIGKILL) leaves NAME.part, whose lock died with it: the reader renames
    it to NAME and reads it (truncated: no summary); a new writer of NAME refuses, saying so."""
    folder = tmp_path / "sessions"
    path = folder / "k.mcap"
    child = subprocess.Popen([sys.executable, "-c", KILLED, str(path), os.path.dirname(__file__)],
                             stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert child.stdout.readline() == "written\n"
        assert is_locked(part_path(path))  # alive: a reader leaves it alone
        with pytest.raises(SessionError, match=r"holds no .mcap session files \(k.mcap.part: still being recorded"):
            session_files(folder)
    finally:
        child.kill()
        child.wait(timeout=10)
    assert part_path(path).exists() and not path.exists()
    files, notes = session_files(folder)  # train's view of the folder
    assert files == [path] and notes == [] and not part_path(path).exists()
    r = read(path)
    recs = small_records()
    assert r.truncated and 0 < len(r.records) < 300 and r.records.tobytes() == recs[: len(r.records)].tobytes()
    assert r.demos[0].complete and len(r.demos[0]) == 120  # closed at its demo_end: kept whole
    path.rename(part_path(path))  # as if killed again
    with pytest.raises(ConfigError, match="was recovered from a recording that was killed"):
        SessionWriter(path, block=True, overwrite=True)
    assert read(path).records.tobytes() == r.records.tobytes()  # the recovered file, not replaced


# --------------------------------------------------------------------------- 3. write errors


class FullDisk(io.RawIOBase):
    """A file that takes ``room`` bytes, then fails as a full disk does (ENOSPC)."""

    def __init__(self, room: int):
        self.room, self.data = room, bytearray()

    def writable(self):
        return True

    def write(self, b):
        take = min(len(b), self.room - len(self.data))
        self.data += bytes(b)[:take]
        if take < len(b):
            raise OSError(errno.ENOSPC, "No space left on device")
        return take

    def tell(self):
        return len(self.data)


@pytest.mark.parametrize("mode", [{"block": True}, {"thread": False}, {}])
def test_a_full_disk_stops_the_recording_at_once_and_keeps_what_was_written(tmp_path, mode):
    disk = FullDisk(60_000)
    w = SessionWriter(disk, chunk_period_ns=50 * MS, **mode)
    recs = small_records(3000)
    stopped = None
    for i, r in enumerate(recs):
        try:
            w.put(r)
            if "thread" in mode:
                w.write_pending(time.monotonic_ns() + 10**9)
            elif "block" not in mode and i % 100 == 99:
                time.sleep(0.02)  # let the writer thread write
        except SessionError as err:
            stopped = i, str(err)
            break
    assert stopped is not None, "the error must come while recording, not at close"
    i, msg = stopped
    assert "No space left on device" in msg and "\n" not in msg
    assert i < 1500  # 60 kB hold a few hundred records: it stopped soon after, not at the end
    with pytest.raises(SessionError, match="No space left on device"):
        w.close()
    kept = tmp_path / "kept.mcap"
    kept.write_bytes(bytes(disk.data))
    r = read(kept)
    assert r.truncated and 0 < len(r.records) <= i
    assert r.records.tobytes() == recs[: len(r.records)].tobytes()  # an exact prefix


def _tmpfs(path: Path, size: str) -> bool:
    path.mkdir()
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


def test_on_a_full_tmpfs_teleop_stops_at_once_keeps_the_file_and_leaves_no_part(tmp_path):
    disk = tmp_path / "disk"
    if not _tmpfs(disk, "2m"):
        pytest.skip("mounting a tmpfs needs root (CAP_SYS_ADMIN)")
    try:
        p = cli("teleop", "--demos", "2", "--out", disk / "x.mcap")  # a demonstration is about 1.6 MB
        lines = p.stderr.strip().splitlines()  # the progress of each demonstration, then the error
        assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
        assert "No space left on device" in lines[-1] and "the recording stopped" in lines[-1]
        assert lines[:-1] == [line for line in lines[:-1] if line.startswith("demo 1/2")]  # no 2/2 'ok'
        assert [f.name for f in disk.iterdir()] == ["x.mcap"]
        r = read(disk / "x.mcap")
        assert r.truncated and r.demos[0].complete and not r.demos[1].complete
    finally:
        subprocess.run(["umount", str(disk)], check=True)


# --------------------------------------------------------------------------- 4. damaged chunks


def _flip(src: Path, dst: Path, offset: int, bit: int = 4) -> None:
    data = bytearray(src.read_bytes())
    data[offset] ^= 1 << bit
    dst.write_bytes(bytes(data))


def test_a_flipped_bit_costs_only_its_chunk(tmp_path):
    src = tmp_path / "s.mcap"
    recs = small_session(src)
    c, after = chunks(src)[2:4]  # records 102-139: the end of demonstration 0, with its demo_end
    lost = (recs["t_ns"] >= c.message_start_time) & (recs["t_ns"] < after.message_start_time)
    for name, offset in (("data", c.chunk_start_offset + c.chunk_length - 100),  # the CRC says which
                         ("length", c.chunk_start_offset + 4)):  # the record's length: framing lost
        bad = tmp_path / f"{name}.mcap"
        _flip(src, bad, offset)
        with pytest.warns(SessionDamagedWarning):
            r = SessionReader(bad)
        assert r.records.tobytes() == recs[~lost].tobytes(), name  # every other chunk, exactly
        assert len(r.skipped) == 1 and str(c.chunk_start_offset) in r.skipped[0] and not r.truncated
        d0, d1 = r.demos
        assert d0.damaged and not d0.complete
        assert not d1.damaged and d1.complete and d1.records.tobytes() == recs[160:280].tobytes()


def test_train_uses_every_readable_demonstration_of_every_file_and_says_what_it_skipped(tmp_path):
    folder = tmp_path / "sessions"
    folder.mkdir()
    synthetic_session(folder / "a.mcap", seed=3)
    b = synthetic_session(folder / "b.mcap", seed=4)
    c = chunks(b)[3]  # 0.5 s of the first demonstration
    _flip(b, b, c.chunk_start_offset + c.chunk_length // 2)
    (folder / "c.mcap").write_bytes(b"not a session" * 10)
    data = load_sessions(folder, DatasetConfig(task="ball-in-box"))
    assert [(Path(s["path"]).name, s["demos"]) for s in data.sessions] == [("a.mcap", 3), ("b.mcap", 2)]
    assert len(data.demos) == 5
    assert data.skipped[0].startswith(f"b.mcap: chunk at byte {c.chunk_start_offset}")
    assert data.skipped[1:] == ["b.mcap demo 0: records lost in a damaged chunk",
                                f"c.mcap: {folder / 'c.mcap'} is not a session file (MCAP)"]
    p = cli("train", folder, "--out", tmp_path / "p.json", "--states", "2", "--restarts", "1", "--no-report",
            "--k", "3", "--jobs", "1")
    assert p.returncode == 0, p.stderr
    assert "trained ball-in-box on 5 demonstrations" in p.stdout and "skipped 3:" in p.stdout
    assert all(line in p.stdout for line in data.skipped)


# --------------------------------------------------------------------------- 5. bounds


def _rewrite_chunk(src: Path, dst: Path, index: int, **fields) -> None:
    """``src`` with chunk ``index``'s record rebuilt with other fields (its CRC as they make it)."""
    from mcap.data_stream import ReadDataStream, RecordBuilder
    from mcap.records import Chunk

    data = src.read_bytes()
    c = chunks(src)[index]
    start, end = c.chunk_start_offset, c.chunk_start_offset + c.chunk_length
    chunk = Chunk.read(ReadDataStream(io.BytesIO(data[start + 9:end])))
    for k, v in fields.items():
        setattr(chunk, k, v)
    b = RecordBuilder()
    chunk.write(b)
    dst.write_bytes(data[:start] + b.end() + data[end:])


def test_a_chunk_over_the_size_cap_is_refused_before_it_is_decompressed(tmp_path):
    """The issue's bomb: a small file whose chunk expands to 1 GiB.  Declared honestly or not,
    the reader allocates no more than the bounds allow."""
    import zstandard

    src = tmp_path / "s.mcap"
    small_session(src)
    zeros = zstandard.ZstdCompressor().compressobj()
    bomb = b"".join(zeros.compress(bytes(1 << 20)) for _ in range(1024)) + zeros.flush()  # 1 GiB of zeros
    assert len(bomb) < 64_000
    cases = {"declared": dict(data=bomb, uncompressed_size=1 << 30, uncompressed_crc=0),
             "understated": dict(data=bomb, uncompressed_size=1000, uncompressed_crc=0)}
    for name, fields in cases.items():
        bad = tmp_path / f"{name}.mcap"
        _rewrite_chunk(src, bad, 1, **fields)
        assert bad.stat().st_size < 120_000
        tracemalloc.start()
        r = read(bad)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 20 << 20, f"{name}: {peak / 2**20:.0f} MiB"
        why = r.skipped[0]  # (then the summary: its offsets moved with the rewritten chunk)
        assert why.startswith("chunk at byte") and ("over the reader's bounds" in why or "decompresses to 1001+" in why)
        assert len(r.records) == 300 - 51  # every other chunk
    assert MAX_CHUNK_BYTES == 256 << 20  # the documented cap


def test_crafted_metadata_and_events_give_one_line_or_a_note(tmp_path):
    for i, fmt in enumerate(('"one"', '{"major": 1}', "[1]", "true", "-3", "1.5", "1e999")):
        path = crafted(tmp_path / f"f{i}.mcap", {"forcelfd.session": {"format": fmt}}, [])
        with pytest.raises(SessionError, match="is not a version number") as err:
            read(path)
        assert "\n" not in str(err.value)
    events = [b'{"kind": "demo_start", "t_ns": 0, "demo": "zero"}', b'{"kind": "demo_start", "t_ns": 0}',
              b'{"kind": "demo_end", "t_ns": 0, "demo": true}', b'{"kind": "demo_start", "t_ns": 0, "demo": 1099511627776}',
              b'{"kind": "demo_start", "t_ns": 0, "demo": 3}', b'{"kind": "demo_end", "t_ns": 5, "demo": 3}',
              b"not json", b"[1, 2]", b'{"kind": 7, "t_ns": 0}', b'{"kind": "x", "t_ns": 1e999}', b"[" * 100_000]
    r = read(crafted(tmp_path / "events.mcap", {"forcelfd.session": {"format": "1"}}, events))
    assert [(d.index, d.complete) for d in r.demos] == [(3, True)]
    assert len(r.events) == 6 and len(r.skipped) == 2
    assert r.skipped[0].startswith("5 events that are not JSON objects with kind and t_ns")
    assert r.skipped[1] == "4 demo_start/demo_end events without an integer demo index"
    nested = "[" * 200_000 + "]" * 200_000
    r = read(crafted(tmp_path / "nested.mcap", {"forcelfd.session": {"format": "1"}, "task": {"deep": nested}}, []))
    assert r.metadata["task"]["deep"] == nested  # kept as text: no RecursionError


def test_the_reader_refuses_a_fifo_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "f.mcap"
    os.mkfifo(fifo)
    with pytest.raises(SessionError, match="is a FIFO: not a session file"):
        SessionReader(fifo)
    with pytest.raises(SessionError, match="a folder"):
        SessionReader(tmp_path)


def test_evaluate_of_unreadable_sessions_leaves_no_folder_behind(tmp_path):
    """The sessions are read before anything is made in --out: a bad input leaves nothing."""
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a session")
    out = tmp_path / "ev"
    p = cli("evaluate", str(bad), "--out", str(out), "--quick")
    assert p.returncode != 0 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not out.exists() or not any(out.rglob("*"))


@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_evaluate_names_the_time_limit_the_user_gave(tmp_path, value):
    p = cli("evaluate", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "ev"), "--eventual-s", value)
    one_line_error(p, 2, "eventual_s")


@pytest.mark.parametrize("flag", ["--demos", "--bottles"])
def test_evaluate_refuses_an_empty_training_set_before_the_first_experiment(tmp_path, flag):
    """Zero demonstrations or bottles to record: refused at once, not after the ball-in-box
    experiments (pouring's bottles were recorded half an hour in)."""
    out = tmp_path / "ev"
    one_line_error(cli("evaluate", "--out", str(out), flag, "0"), 2, f"{flag} must be at least 1, got 0")
    assert not out.exists()


@pytest.mark.parametrize("value", ["nan", "0", "-2"])
def test_replay_names_the_time_limit_the_user_gave(tmp_path, value):
    p = cli("replay", "--controller", "hand-coded", "--trials", "1", "--no-record", "--max-trial-s", value)
    one_line_error(p, 2, "--max-trial-s must be a finite number of seconds > 0")


@pytest.mark.parametrize("task, flag, value, own", [("pouring", "--positions", "3", "--fill-ml"),
                                                     ("ball-in-box", "--fill-ml", "300", "--positions")])
def test_a_start_option_of_the_other_task_is_refused_not_ignored(tmp_path, task, flag, value, own):
    """``--positions`` for pouring, ``--fill-ml`` for ball-in-box: the trials used to start from
    the task's defaults without a word."""
    p = cli("replay", "--controller", "teacher", "--task", task, flag, value, "--trials", "1", "--no-record")
    one_line_error(p, 2, f"{flag} does not apply to {task}: its trials start from {own}")


@pytest.mark.parametrize("value", ["-1", "nan", "601"])
def test_teleop_names_the_demonstration_limit_the_user_gave(tmp_path, value):
    p = cli("teleop", "--demos", "1", "--out", str(tmp_path / "t.mcap"), "--max-demo-s", value)
    one_line_error(p, 2, "--max-demo-s must be in (0, 600] s")
    assert not (tmp_path / "t.mcap").exists()


@pytest.mark.parametrize("flag, value", [("--rt-priority", "50"), ("--cpu", "1")])
def test_teleop_refuses_wall_clock_settings_on_the_simulated_clock(tmp_path, flag, value):
    """They were ignored: the session ran on the simulated clock (teach refused them already)."""
    p = cli("teleop", "--demos", "1", "--out", str(tmp_path / "t.mcap"), flag, value)
    one_line_error(p, 2, "are for the wall clock: add --realtime")
    assert not (tmp_path / "t.mcap").exists()


def test_cutoff_on_a_fifo_says_it_is_not_a_regular_file(tmp_path):
    fifo = tmp_path / "f.npy"
    os.mkfifo(fifo)
    p = cli("cutoff", str(fifo), timeout=30)
    one_line_error(p, 1, "not a regular file")
