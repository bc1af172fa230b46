"""Traffic capture: python-can's BLF / ASC loggers, read back frame for frame."""

from __future__ import annotations

import itertools
import subprocess
import sys

import can
import numpy as np
import pytest

from forcelfd.devices import ATIFTDriver, Capture, FaultInjector, HapticDriver, serviced_ft, serviced_haptic
from forcelfd.errors import ConfigError

_channels = itertools.count()


def _key(m: can.Message, keep_error_class: bool = True):
    if m.is_error_frame and not keep_error_class:
        return "error frame"
    return m.arbitration_id, m.is_extended_id, m.is_error_frame, m.dlc, bytes(m.data)


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_capture_reads_back_frame_for_frame(tmp_path, suffix):
    ch = f"test_capture_{next(_channels)}"
    faults = FaultInjector(seed=5)
    sbus, node = serviced_ft(ch, faults=faults)
    monitor = can.Bus(interface="virtual", channel=ch)  # an independent record of the traffic
    path = tmp_path / f"traffic{suffix}"
    drv = ATIFTDriver(bus=sbus)
    try:
        with Capture(path, bus_config=f"virtual:{ch}") as cap:
            drv.connect()
            for i in range(60):
                if i in (10, 20, 30):
                    faults.inject(("error_frame", "unknown_id", "wrong_dlc")[i // 10 - 1])
                drv.read()
        expected = []
        while (m := monitor.recv(0)) is not None:
            expected.append(m)
    finally:
        sbus.shutdown()
        node.close()
        monitor.shutdown()
    got = list(can.LogReader(str(path)))
    assert cap.frames == len(expected) == len(got) > 60 * 3
    # ASC writes an error frame as a bare "ErrorFrame" event (no class, no data); BLF keeps it.
    full = suffix == ".blf"
    assert [_key(m, full) for m in got] == [_key(m, full) for m in expected]
    assert sum(m.is_error_frame for m in got) == 1
    # Time stamps: the same spacing as on the bus (ASC keeps microseconds).
    t_got = np.array([m.timestamp for m in got]) - got[0].timestamp
    t_exp = np.array([m.timestamp for m in expected]) - expected[0].timestamp
    assert np.max(np.abs(t_got - t_exp)) < 2e-6 and np.all(np.diff(t_got) >= 0)


def test_python_can_player_replays_a_capture(tmp_path):
    ch = f"test_capture_{next(_channels)}"
    sbus, node = serviced_haptic(ch)
    path = tmp_path / "haptic.blf"
    drv = HapticDriver(bus=sbus)
    try:
        with Capture(path, bus_config=f"virtual:{ch}") as cap:
            drv.connect()
            for _ in range(20):
                drv.read()
                drv.send_force(np.array([1.0, 0, 0, 0, 0, 0]))
            drv.disconnect()
    finally:
        sbus.shutdown()
        node.close()
    out = subprocess.run([sys.executable, "-m", "can.player", "-v", "--ignore-timestamps", "-i", "virtual",
                          "-c", "replay", str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("Timestamp:")]
    assert len(lines) == cap.frames
    assert sum("ID:      210" in ln for ln in lines) == 21  # 20 commands and the zero at disconnect


def test_capture_arguments_are_checked(tmp_path):
    with pytest.raises(ConfigError, match=".blf or .asc"):
        Capture(tmp_path / "x.csv", bus_config="virtual:x")
    with pytest.raises(ConfigError, match="either a bus_config or an open bus"):
        Capture(tmp_path / "x.blf")
