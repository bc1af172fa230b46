"""One contract for every F/T sensor driver, run on the simulated devices here and, behind a
flag, on hardware (as python-can's back-to-back tests do):

    FORCELFD_HW_NETFT=192.168.1.1 python -m pytest tests/test_ft_contract.py -k hardware

The simulated runs also recover a known wrench; hardware runs check what holds on any sensor:
it connects, reads finite samples on time, tares, and disconnects cleanly."""

import os
import socket
import struct
import time

import numpy as np
import pytest

from forcelfd.devices import netft
from forcelfd.devices.plugins import ATI_NETCANOEM, ATI_NETFT
from forcelfd.devices.sim_nodes import serviced_ft
from forcelfd.errors import DeviceTimeoutError, ProtocolError
from forcelfd.registry import FT_SENSORS

TRUE_WRENCH = np.array([1.5, -2.25, 9.81, 0.125, -0.0625, 0.03125])


class _NetFT:
    """ati-netft on a simulated RDT node on loopback."""

    name = "ati-netft"

    def __enter__(self):
        self.wrench = TRUE_WRENCH.copy()
        self.node = netft.SimNetFT(lambda: self.wrench).start()
        host, port = self.node.address
        self.driver = ATI_NETFT.open(f"{host}:{port}", None, None)
        return self

    def __exit__(self, *exc):
        self.driver.disconnect()
        self.node.close()

    def set_wrench(self, w):
        self.wrench = np.asarray(w, dtype=float)


class _NetCANOEM:
    """ati-netcanoem on its simulated CAN node, serviced on a virtual bus."""

    name = "ati-netcanoem"

    def __enter__(self):
        from forcelfd.ftcal import FTCalibration

        self.cal = FTCalibration()
        self.set_wrench(TRUE_WRENCH)
        self.bus, self.node = serviced_ft("contract-ft", gauge_source=lambda: self.gauges)
        self.driver = ATI_NETCANOEM.open("virtual:contract-ft", self.bus, None)
        return self

    def __exit__(self, *exc):
        self.driver.disconnect()
        self.bus.shutdown()
        self.node.close()

    def set_wrench(self, w):
        self.gauges = np.round(self.cal.wrench_to_gauges(np.asarray(w, dtype=float))).astype(np.int16)


@pytest.fixture(params=[_NetFT, _NetCANOEM], ids=lambda c: c.name)
def sim(request):
    with request.param() as s:
        yield s


def test_every_ft_plugin_is_an_entry_point():
    import tomllib
    from pathlib import Path

    meta = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    eps = meta["project"]["entry-points"]["forcelfd.ft_sensors"]
    assert eps["ati-netft"] == "forcelfd.devices.plugins:ATI_NETFT"
    for name, target in eps.items():  # each loads (registered here too when not reinstalled yet)
        if name not in FT_SENSORS.names():
            FT_SENSORS.register(name, target)
        assert FT_SENSORS.load(name).kind == "ft" and FT_SENSORS.load(name).name == name


def test_contract_connect_read_tare_disconnect(sim):
    d = sim.driver
    assert not d.is_connected
    d.connect()
    d.connect()  # idempotent
    assert d.is_connected and d.calibration is not None
    s = d.read()
    for _ in range(5000):  # the stream's first records (reads wait 0.5 ms each for one)
        if s.ok:
            break
        s = d.read()
    assert s.ok and s.gauges.shape == (6,) and s.wrench_sensor.shape == (6,)
    # a known wrench is recovered, to the sensor's quantisation (NETCANOEM int16 gauges, RDT 1e-6)
    tol = 0.02 if sim.name == "ati-netcanoem" else 1e-6
    np.testing.assert_allclose(s.wrench_sensor, TRUE_WRENCH, atol=tol)
    bias = d.tare(20)
    assert bias.shape == (6,)
    sim.set_wrench(TRUE_WRENCH + [0.5, 0, 0, 0, 0, 0.01])
    s = next(x for x in (d.read() for _ in range(5000)) if x.ok and abs(x.wrench_sensor[0] - 0.5) < 0.1)
    np.testing.assert_allclose(s.wrench_sensor, [0.5, 0, 0, 0, 0, 0.01], atol=tol)
    d.disconnect()
    d.disconnect()
    assert not d.is_connected


def test_netft_stale_when_the_box_stops_and_a_silent_box_times_out():
    with _NetFT() as sim:
        d = sim.driver
        d.connect()
        assert any(d.read().ok for _ in range(5000))
        sim.node.pause()  # the box stops streaming
        s = next(x for x in (d.read() for _ in range(100)) if x.stale)  # once what was in flight is read
        assert s.stale and d.stats.stale >= 1 and d.stats.by_reason["timeout"] >= 1
    # nobody there: one line, naming the device and what to check
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    try:
        drv = netft.NetFTDriver(netft.NetFTConfig(host="127.0.0.1", port=silent.getsockname()[1],
                                                  connect_timeout_s=0.05))
        with pytest.raises(DeviceTimeoutError, match="sent no RDT record") as err:
            drv.connect()
        assert "\n" not in str(err.value) and not drv.is_connected
    finally:
        silent.close()


def test_rdt_codecs_match_the_protocol_layout():
    # the layout written out with struct: network order, 0x1234, command, count
    assert netft.encode_request(netft.CMD_START_RT, 0) == bytes.fromhex("1234000200000000")
    assert netft.decode_request(struct.pack(">HHI", 0x1234, 0x42, 7)) == (0x42, 7)
    rec = struct.pack(">III6i", 5, 9, 0x80000000, 1, -2, 3, -4, 5, -2**31)
    assert netft.decode_record(rec) == (5, 9, 0x80000000, (1, -2, 3, -4, 5, -2**31))
    assert netft.encode_record(5, 9, 0x80000000, (1, -2, 3, -4, 5, -2**31)) == rec
    for bad in (rec[:-1], rec + b"\0"):
        with pytest.raises(ProtocolError):
            netft.decode_record(bad)
    with pytest.raises(ProtocolError):
        netft.decode_request(struct.pack(">HHI", 0x4321, 2, 0))


def test_netft_set_bias_and_status_flags():
    status = {"v": 0}
    with netft.SimNetFT(lambda: TRUE_WRENCH, status_source=lambda: status["v"]) as node:
        d = netft.NetFTDriver(netft.NetFTConfig(*node.address))
        d.connect()
        try:
            d.set_box_bias()
            s = next(x for x in (d.read() for _ in range(5000)) if x.ok and not x.gauges.any())
            np.testing.assert_array_equal(s.wrench_sensor, np.zeros(6))
            status["v"] = 0x80000001
            s = next(x for x in (d.read() for _ in range(5000)) if x.flags)
            assert s.flags == ("error",) and not s.ok and d.stats.status_errors >= 1
        finally:
            d.disconnect()
        for _ in range(200):  # the box's thread takes the stop command when it gets the CPU
            if node.commands[-1] == netft.CMD_STOP:
                break
            time.sleep(0.01)
        assert node.commands[0] == netft.CMD_START_RT and node.commands[-1] == netft.CMD_STOP


@pytest.mark.skipif(not os.environ.get("FORCELFD_HW_NETFT"), reason="set FORCELFD_HW_NETFT=HOST[:PORT] for a Net F/T")
def test_hardware_netft_contract():
    d = ATI_NETFT.open(os.environ["FORCELFD_HW_NETFT"], None, None)
    d.connect()
    try:
        samples = [d.read() for _ in range(1000)]
        ok = [s for s in samples if s.ok]
        assert len(ok) > 990 and all(np.isfinite(s.wrench_sensor).all() for s in ok)
        d.tare(100)
        assert np.abs(np.mean([d.read().wrench_sensor for _ in range(100)], axis=0)).max() < 1.0
    finally:
        d.disconnect()
