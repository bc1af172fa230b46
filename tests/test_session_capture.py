"""forcelfd teleop --capture DIR: a BLF file per bus on the session's clock, read back with
python-can's BLFReader (an independent reader) and replayed by can.player."""

import struct
import subprocess
import sys

import can
import numpy as np
import pytest

from forcelfd.cli import main
from forcelfd.session import SessionReader

REQUEST, GAUGES_024 = 0x200, 0x200  # NETCANOEM base 0x20: the request and the status + sg0, sg2, sg4 reply
SYNC = 0x080


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    d = tmp_path_factory.mktemp("capture")
    assert main(["teleop", "--sim", "--demos", "1", "--max-demo-s", "0.4", "--out", str(d / "s.mcap"),
                 "--capture", str(d / "can")]) == 0
    return d


def _frames(path):
    return list(can.BLFReader(str(path)))


def test_every_frame_is_on_the_session_clock_and_holds_what_the_session_recorded(captured):
    rec = SessionReader(captured / "s.mcap").records
    ft, hap = _frames(captured / "can" / "ft.blf"), _frames(captured / "can" / "haptic.blf")
    t = rec["t_ns"]
    for frames in (ft, hap):
        ts = np.array([round(m.timestamp * 1e9) for m in frames])
        assert np.isin(ts, t).all() and (np.diff(ts) >= 0).all()  # the simulated clock's cycle times
    # one gauge request and one SYNC per cycle, sent at the cycle's time
    req = [round(m.timestamp * 1e9) for m in ft if m.arbitration_id == REQUEST and not m.is_rx]
    syncs = [round(m.timestamp * 1e9) for m in hap if m.arbitration_id == SYNC and not m.is_rx]
    np.testing.assert_array_equal(req, t)
    np.testing.assert_array_equal(syncs, t)
    # the reply taken in a cycle carries the gauges the session recorded in that cycle
    # (big-endian status u16, sg0, sg2, sg4 int16: decoded here with struct, not our codec)
    by_t = {round(m.timestamp * 1e9): m for m in ft if m.arbitration_id == GAUGES_024 and m.is_rx}
    fresh = rec[rec["ft_stale"] == 0]
    assert len(fresh) > 0.9 * len(rec)
    for r in fresh:
        status, g0, g2, g4 = struct.unpack(">Hhhh", by_t[int(r["t_ns"])].data)
        assert (g0, g2, g4) == tuple(int(g) for g in r["gauges"][[0, 2, 4]]) and status == r["ft_status"]


def test_can_player_replays_each_file(captured):
    for name in ("ft", "haptic"):
        path = captured / "can" / f"{name}.blf"
        n = len(_frames(path))
        channel = f"replay-{name}"
        rx = can.Bus(interface="virtual", channel=channel)
        try:  # can.player in this process, onto a virtual bus that this test listens to
            from can import player

            argv, sys.argv = sys.argv, ["can.player", "-i", "virtual", "-c", channel, "--ignore-timestamps",
                                        str(path)]
            try:
                player.main()
            finally:
                sys.argv = argv
            got = 0
            while rx.recv(0) is not None:
                got += 1
        finally:
            rx.shutdown()
        assert got == n
    out = subprocess.run([sys.executable, "-m", "can.player", "-v", "-i", "virtual", "-c", "x",
                          "--ignore-timestamps", str(captured / "can" / "ft.blf")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and sum(" ID: " in line or "ID:" in line for line in out.stdout.splitlines()) == \
        len(_frames(captured / "can" / "ft.blf"))


def test_a_capture_file_in_the_way_stops_teleop_before_it_records(tmp_path, capsys):
    cap = tmp_path / "can"
    cap.mkdir()
    (cap / "ft.blf").write_bytes(b"an earlier capture")
    code = main(["teleop", "--sim", "--demos", "1", "--max-demo-s", "0.2", "--out", str(tmp_path / "s.mcap"),
                 "--capture", str(cap)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "--overwrite" in err[0]
    assert (cap / "ft.blf").read_bytes() == b"an earlier capture"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["can"] and sorted(p.name for p in cap.iterdir()) == ["ft.blf"]


def test_wall_clock_capture_uses_the_monotonic_time_base(tmp_path):
    out = tmp_path / "s.mcap"
    assert main(["teleop", "--realtime", "--demos", "1", "--max-demo-s", "0.3", "--out", str(out),
                 "--capture", str(tmp_path / "can")]) == 0
    r = SessionReader(out)
    t = r.records["t_ns"]
    clock = r.metadata["clock"]
    assert clock["kind"] == "wall" and isinstance(clock["epoch_ns"], int)
    offset = clock["epoch_ns"] - clock["monotonic_ns"]
    for name in ("ft", "haptic"):
        epoch = np.array([m.timestamp for m in _frames(tmp_path / "can" / f"{name}.blf")])
        assert len(epoch) >= len(t)  # a request (and replies) every cycle
        # dates, by the session's recorded reference: back on time.monotonic_ns they fall within
        # the recording (the last replies may come while the loop closes); BLF keeps its start to
        # the millisecond, float seconds of a date to about 0.5 us
        ts = epoch * 1e9 - offset
        assert epoch.min() > 1.6e9
        assert ts.min() >= t[0] - 2_000_000 and ts.max() <= t[-1] + 1_000_000_000


def test_replay_captures_each_trial_beside_its_session(tmp_path, capsys):
    out = tmp_path / "rp"
    assert main(["replay", "--controller", "teacher", "--trials", "2", "--positions", "1,2", "--max-trial-s", "0.3",
                 "--out", str(out), "--capture", "--json"]) == 0
    capsys.readouterr()
    sessions = sorted(out.glob("*.mcap"))
    assert len(sessions) == 2
    for s in sessions:
        t = SessionReader(s).records["t_ns"]
        req = [round(m.timestamp * 1e9) for m in _frames(s.with_suffix(".can") / "ft.blf")
               if m.arbitration_id == REQUEST and not m.is_rx]
        np.testing.assert_array_equal(req, t)  # that trial's cycles, on its clock
    assert main(["replay", "--controller", "teacher", "--trials", "1", "--out", str(out), "--live", "--jobs", "2"]) != 0
    assert "--jobs 1" in capsys.readouterr().err
