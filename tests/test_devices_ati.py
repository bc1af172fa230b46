"""ATI NETCANOEM driver against the simulated sensor node on a python-can virtual bus."""

from __future__ import annotations

import itertools

import can
import numpy as np
import pytest

from forcelfd.devices import ATIFTConfig, ATIFTDriver, BusConfig, SimFTNode, serviced_ft
from forcelfd.errors import ConfigError, DataError, DeviceError, DeviceTimeoutError
from forcelfd.ftcal import FTCalibration

_channels = itertools.count()


def channel(tag: str) -> str:
    return f"test_ati_{tag}_{next(_channels)}"


@pytest.fixture
def make_ft():
    made = []

    def make(config_kwargs=None, **node_kwargs):
        sbus, node = serviced_ft(channel("sv"), **node_kwargs)
        drv = ATIFTDriver(ATIFTConfig(**(config_kwargs or {})), bus=sbus)
        made.append((drv, sbus, node))
        return drv, node

    yield make
    for drv, sbus, node in made:
        drv.disconnect()
        sbus.shutdown()
        node.close()


def test_connect_reads_identity_and_calibration_exactly(make_ft):
    drv, node = make_ft(serial="FT9876", firmware=(4, 2, 311))
    drv.connect()
    assert drv.serial == "FT9876" and drv.firmware == (4, 2, 311) and drv.units == (2, 3)
    # The default matrix is float32-representable, so it crosses the bus exactly.
    assert np.array_equal(drv.calibration.matrix, node.calibration.matrix)
    assert (drv.calibration.counts_per_force, drv.calibration.counts_per_torque) == (1_000_000, 1_000_000)


def test_non_si_units_are_converted_to_newtons_and_newton_metres(make_ft):
    drv, node = make_ft(units=(1, 1))  # lbf and lbf-in on the wire
    drv.connect()
    assert drv.units == (1, 1)
    # Only the float32 rounding of the rows in lbf / lbf-in remains.
    assert np.allclose(drv.calibration.matrix, node.calibration.matrix, rtol=1.2e-7, atol=0)
    drv.tare(1)
    s = drv.read()
    expected = node.calibration.gauges_to_wrench(node.last_gauges, drv.bias)
    assert np.allclose(s.wrench_sensor, expected, rtol=1e-6, atol=1e-9)


def test_read_gives_the_calibrated_wrench_of_the_gauges_the_node_sent(make_ft):
    drv, node = make_ft()
    drv.connect()
    for _ in range(50):
        s = drv.read()
        assert not s.stale and s.ok and s.status == 0
        assert np.array_equal(s.gauges, node.last_gauges)
        assert np.array_equal(s.wrench_sensor, drv.calibration.gauges_to_wrench(node.last_gauges, drv.bias))
    assert drv.stats.requests == drv.stats.good == 50 and drv.stats.stale == 0


def test_tare_recovers_the_gauge_offset_and_the_true_wrench_within_quantization(make_ft):
    cal = FTCalibration()
    offset = np.array([310, -205, 150, -95, 240, -60])
    drv, node = make_ft(calibration=cal, gauge_source=lambda: offset)
    drv.connect()
    assert np.array_equal(drv.tare(20), offset)
    assert np.array_equal(drv.read().wrench_sensor, np.zeros(6))

    # Now the plain sinusoid with the same offset: the wrench after tare is the true one up
    # to the rounding of each gauge to an integer (half a count through |C| / counts).
    from forcelfd.devices.sim_nodes import SineGauges

    src = SineGauges(cal, offset=offset)
    node.gauge_source = src
    bound = 0.5 * np.abs(cal.matrix).sum(axis=1) / 1_000_000
    for _ in range(100):
        s = drv.read()
        assert np.all(np.abs(s.wrench_sensor - src.last_wrench) <= bound + 1e-12)


def test_status_bits_are_surfaced_as_flags_and_counted(make_ft):
    status = {"word": 0}
    drv, node = make_ft(status_source=lambda: status["word"])
    drv.connect()
    assert drv.read().ok
    status["word"] = 0x8000 | 0x0040 | 0x0001
    s = drv.read()
    assert not s.stale and not s.ok and s.status == 0x8041
    assert s.flags == ("watchdog_reset", "bad_calibration", "any_error")
    status["word"] = 0
    assert drv.read().ok
    assert drv.stats.status_errors == 1


def test_saturated_gauges_are_flagged(make_ft):
    drv, _ = make_ft(gauge_source=lambda: np.array([0, 32767, 0, 0, 0, 0]))
    drv.connect()
    assert drv.read().flags == ("saturated",)


def test_threaded_node_on_the_wall_clock():
    ch = channel("thr")
    node = SimFTNode(can.Bus(interface="virtual", channel=ch), gauge_source=lambda: np.array([100, 0, -100, 5, 6, 7]))
    node.start()
    drv = ATIFTDriver(ATIFTConfig(bus=f"virtual:{ch}", reply_timeout_s=0.05))
    try:
        drv.connect()
        expected = drv.calibration.gauges_to_wrench([100, 0, -100, 5, 6, 7])
        samples = [drv.read() for _ in range(200)]
    finally:
        drv.disconnect()
        node.close()
    fresh = [s for s in samples if not s.stale]
    assert len(fresh) >= 195  # a generous 50 ms deadline: timing is the bench's job, not a test's
    assert all(np.array_equal(s.wrench_sensor, expected) for s in fresh)
    assert drv.stats.stale == len(samples) - len(fresh)


def test_connect_without_a_sensor_times_out_with_a_clear_error():
    drv = ATIFTDriver(ATIFTConfig(bus=f"virtual:{channel('none')}", connect_timeout_s=0.01, connect_retries=1))
    with pytest.raises(DeviceTimeoutError, match="did not answer the serial-number request within 0.01 s"):
        drv.connect()
    assert not drv.is_connected


def test_a_sensor_at_another_base_id_is_not_answered(make_ft):
    drv, _ = make_ft(config_kwargs={"base_id": 0x21, "connect_timeout_s": 0.01, "connect_retries": 0})
    with pytest.raises(DeviceTimeoutError, match="0x21"):
        drv.connect()


def test_read_before_connect_and_bad_arguments_raise_forcelfd_errors(make_ft):
    drv, _ = make_ft()
    with pytest.raises(DeviceError, match="not connected"):
        drv.read()
    drv.connect()
    with pytest.raises(DataError, match="positive number"):
        drv.tare(0)
    for kwargs, match in [({"base_id": 0x80}, "0x01-0x7F"), ({"calibration_index": 16}, "0-15"),
                          ({"reply_timeout_s": 0}, "positive"), ({"bus": "can0"}, "INTERFACE:CHANNEL"),
                          ({"bus": "nosuchcan:x"}, "unknown CAN interface")]:
        with pytest.raises(ConfigError, match=match):
            ATIFTConfig(**kwargs)


def test_bus_config_parses_interface_channel_and_bitrate():
    assert BusConfig.parse("socketcan:can0") == BusConfig("socketcan", "can0", 1_000_000)
    assert BusConfig.parse("pcan:PCAN_USBBUS1@500000") == BusConfig("pcan", "PCAN_USBBUS1", 500_000)
    for bad in ("virtual:", "virtual:x@fast", "virtual:x@5"):
        with pytest.raises(ConfigError):
            BusConfig.parse(bad)
