"""``forcelfd identify`` and ``forcelfd teleop`` with a lab's devices, through the code path a
hardware device takes: the ``ati-netft`` plug-in opened by name on an address (its driver's
own UDP link) against the simulated Net F/T box on loopback, and the simulated arm through the
arms registry, on the wall clock (forcelfd.app.identify).

The box streams what the sensor model reads of the simulated world (its offset, noise and
quantised gauges, converted to N and N m and sent as RDT counts), fed each cycle by a stepper
on the identification's clock; the truth is the rigid empty container and the sensor model's
offset, and the bounds are test_calibrate's.  The payload file's host bias is a wrench (N, N m),
so a Net F/T's 32-bit counts fit it; version 1 files (NETCANOEM gauges) still read."""

from __future__ import annotations

import json
import math
import socket
from dataclasses import replace

import numpy as np
import pytest

from forcelfd import cli
from forcelfd.app.identify import DeviceIdentify, DeviceIdentifyConfig
from forcelfd.calibrate import IdentifiedPayload
from forcelfd.devices import netft
from forcelfd.ftcal import FTCalibration
from forcelfd.registry import FT_SENSORS
from forcelfd.session import SessionReader
from forcelfd.tasks.ball_in_box import make_world
from forcelfd.tasks.sensor_model import SensorModel, SensorModelConfig

STILL = SensorModelConfig(drift_per_s=(0.0,) * 6)  # no drift: the offset is the truth (as test_calibrate's rig)
SEED = 3


@pytest.fixture(scope="module", autouse=True)
def netft_registered():
    if "ati-netft" not in FT_SENSORS.names():  # the entry point before a reinstall
        FT_SENSORS.register("ati-netft", "forcelfd.devices.plugins:ATI_NETFT")


class _Latest:
    def __init__(self, value):
        self.value = value

    def get(self):
        return self.value


@pytest.fixture(scope="module")
def truth():
    world, _ = make_world(with_ball=False, compliant=False)
    return world.payload_params_true(), FTCalibration().gauges_to_wrench(STILL.bias_gauges)


def _identify_through(ft_device: str, sensor_box):
    """Identify with ``ft_device`` opened by name on the bus ``sensor_box`` gives and sim-ur5:
    ``sensor_box(feed) -> (bus, close)`` starts the simulated device, which reads
    ``feed.value`` (the sensor model's gauges of the simulated world, set by a stepper on the
    identification's clock after each world step).  (IdentifiedPayload, driver stats, box)."""
    gauges = _Latest(np.zeros(6))
    bus, box, close = sensor_box(gauges)
    try:
        with DeviceIdentify(DeviceIdentifyConfig(ft_bus=bus, ft_device=ft_device, arm="sim-ur5",
                                                 seed=SEED)) as session:
            sensor = SensorModel(config=replace(STILL, seed=SEED))

            def feed(t_ns: int) -> None:
                gauges.value = sensor.gauges(session.world.sample.wrench_sensor, t_ns)

            session.clock.add_stepper(feed)
            return session.run(), session.ft.stats, box
    finally:
        close()


def _netft_box(gauges):
    # the box streams the gauges converted to N and N m (RDT counts of 1e-6), at 2 kHz (a real
    # one at up to 7 kHz): a record is waiting at each read
    cal = FTCalibration()
    box = netft.SimNetFT(lambda: cal.gauges_to_wrench(gauges.value), period_s=0.0005).start()
    host, port = box.address
    return f"{host}:{port}", box, box.close


def _netcanoem_node(gauges):
    import can

    from forcelfd.devices import SimFTNode

    channel = f"identify-hw-{id(gauges):x}"  # the driver opens its own bus on it, as on hardware
    node = SimFTNode(can.Bus(interface="virtual", channel=channel), gauge_source=gauges.get).start()
    return f"virtual:{channel}", node, node.close


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """Identify through ati-netft (opened by name on the box's address) and sim-ur5."""
    ident, stats, box = _identify_through("ati-netft", _netft_box)
    path = tmp_path_factory.mktemp("netft") / "box.json"
    ident.save(path)
    return ident, stats, len(box.sent), path


def _check_recovered(ident, truth):
    pi, bias = truth
    p, s = ident.params, ident.summary
    assert p.mass_kg == pytest.approx(pi[0], rel=0.01)
    assert np.linalg.norm(p.com_sensor_m - pi[1:4] / pi[0]) < 2e-3
    assert np.all(np.abs(p.bias - bias) < np.r_[0.05, 0.05, 0.05, 0.003, 0.003, 0.003])
    return f"mass error {1e3 * (p.mass_kg - pi[0]):+.3f} g, com error " \
           f"{1e3 * np.linalg.norm(p.com_sensor_m - pi[1:4] / pi[0]):.3f} mm, windows held {s['windows_held']}"


def test_identify_with_the_netft_and_the_arm_by_name_recovers_the_container(identified, truth):
    ident, stats, sent, _ = identified
    s = ident.summary
    print(_check_recovered(ident, truth), f"good reads {stats.good}, stale {stats.stale}, records sent {sent}")
    # the F/T was read in every cycle of every window held, and each pose's valid samples were
    # good reads of records that crossed UDP (stale ones on a busy host only held more windows)
    assert stats.requests == s["window_cycles"] * sum(s["windows_held"])
    assert stats.good >= math.ceil(0.9 * s["window_cycles"]) * len(s["poses"]) and sent >= stats.good
    assert s["devices"]["ft"]["name"] == "ati-netft" and s["devices"]["ft"]["protocol"] == "ATI RDT over UDP"
    assert s["devices"]["arm"]["name"] == "sim-ur5" and s["clock"] == "wall"


def test_identify_with_a_netcanoem_on_its_own_can_bus(truth):
    """The CAN path as on hardware: the driver opens "virtual:CHANNEL" itself, where a
    threaded NETCANOEM node answers (as a sensor on socketcan:can0 would)."""
    ident, stats, node = _identify_through("ati-netcanoem", _netcanoem_node)
    print(_check_recovered(ident, truth), f"good {stats.good}, stale {stats.stale}")
    assert node.requests >= stats.good and ident.summary["devices"]["ft"]["serial"] == "FTSIM001"
    assert ident.summary["devices"]["ft"]["bus"].startswith("virtual:identify-hw-")


def test_the_payload_file_keeps_the_host_bias_as_a_wrench(identified):
    ident, _, _, path = identified
    d = json.loads(path.read_text())
    assert d["version"] == 2 and "host_bias_gauges" not in d["sensor"]
    assert d["sensor"] == {"serial": "NETFT", "host_bias_wrench": [0.0] * 6}  # identified untared
    loaded = IdentifiedPayload.load(path)
    assert loaded.params == ident.params and loaded.summary["devices"]["ft"]["name"] == "ati-netft"
    # a Net F/T tared at 32-bit counts (beyond int16): converted through its own calibration
    cal = FTCalibration(matrix=np.eye(6))
    tare = np.array([2_500_000.0, -1_000_000, 4_000_000, 50_000, -20_000, 10_000])
    np.testing.assert_allclose(loaded.params_for(cal, tare).bias, ident.params.bias - tare / 1e6, atol=1e-12)


def test_a_version_1_file_with_gauges_still_reads_and_converts_alike(identified, tmp_path):
    """The old form (NETCANOEM gauges) and the new (their wrench) give the same parameters for
    any tare now; teleop takes the old file."""
    _, _, _, path = identified
    cal = FTCalibration()
    gauges = np.array([310.0, -205, 150, -95, 240, -60])
    new = json.loads(path.read_text())
    new["identification"]["task"] = "ball-in-box"
    new["sensor"] = {"serial": "FTSIM001", "host_bias_wrench": cal.gauges_to_wrench(gauges).tolist()}
    old = json.loads(json.dumps(new))
    old["version"], old["sensor"] = 1, {"serial": "FTSIM001", "host_bias_gauges": gauges.tolist()}
    a, b = IdentifiedPayload.from_dict(old, "old"), IdentifiedPayload.from_dict(new, "new")
    for now in (np.zeros(6), gauges, np.array([-800.0, 400, 1200, 30, -70, 90])):
        np.testing.assert_allclose(a.params_for(cal, now).bias, b.params_for(cal, now).bias, atol=1e-12)
    # written back as it was read: an old file stays an old file
    assert a.to_dict()["version"] == 1 and a.to_dict()["sensor"] == old["sensor"]
    old_file = tmp_path / "v1.json"
    old_file.write_text(json.dumps(old))
    from forcelfd.app.teach import TeachConfig, TeachSession

    with TeachSession(TeachConfig(seed=1, payload=str(old_file)), out=None) as s:
        assert np.allclose(s.payload.bias, a.params_for(cal, s.ft.bias).bias)  # the sim's driver is untared


def test_teleop_with_the_netft_records_the_box(identified, tmp_path, capsys):
    """``forcelfd teleop --realtime --ft-device ati-netft --ft-bus HOST:PORT --payload FILE``:
    a short session whose F/T readings are the box's records."""
    _, _, _, payload = identified
    load = np.array([0.5, -0.25, -2.0, 0.01, -0.02, 0.005])  # what the box reads, N and N m
    box = netft.SimNetFT(lambda: load, period_s=0.0005).start()
    host, port = box.address
    out = tmp_path / "netft.mcap"
    try:
        code = cli.main(["teleop", "--realtime", "--ft-device", "ati-netft", "--ft-bus", f"{host}:{port}",
                         "--payload", str(payload), "--demos", "1", "--max-demo-s", "0.3", "--out", str(out),
                         "--json"])
        res = json.loads(capsys.readouterr().out)
    finally:
        box.close()
    assert code == 0 and res["demos"] == 1 and res["records"] > 0
    r = SessionReader(out)
    ft = r.metadata["devices"]["ft"]
    assert ft["protocol"] == "ATI RDT over UDP" and ft["bus"] == f"{host}:{port}" and ft["simulated"] is False
    rec = r.records
    good = rec[rec["ft_stale"] == 0]
    assert len(good) > 0.5 * len(rec)  # not a timing claim: most cycles found a record waiting
    np.testing.assert_allclose(good["wrench_raw"], np.tile(load, (len(good), 1)), atol=1e-6)  # RDT: 1e-6 per count
    np.testing.assert_array_equal(good["gauges"], np.tile(np.round(load * 1e6), (len(good), 1)))


def test_hardware_identify_errors_are_one_line(tmp_path, capsys):
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # bound, never answers
    silent.bind(("127.0.0.1", 0))
    out = tmp_path / "p.json"
    try:
        code = cli.main(["identify", "--ft-device", "ati-netft", "--ft-bus", "127.0.0.1:%d" % silent.getsockname()[1],
                         "--out", str(out)])
    finally:
        silent.close()
    err = capsys.readouterr().err
    assert code != 0 and err.count("\n") == 1 and "sent no RDT record" in err and not out.exists()
    code = cli.main(["identify", "--ft-device", "ati-netft", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "has no simulated node: give its bus" in err and not out.exists()
    code = cli.main(["identify", "--sim", "--ft-bus", "127.0.0.1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "exclude each other" in err and not out.exists()


def test_a_sensor_the_arm_does_not_move_is_refused(tmp_path, capsys):
    """A box on the bench (its readings the same in every pose, with the noise of a real one):
    the mass it gives is noise, refused in one line saying to check the arm; no file."""
    rng = np.random.default_rng(0)
    bench = np.array([0.3, -0.2, -5.0, 0.01, 0.02, -0.01])
    box = netft.SimNetFT(lambda: bench + rng.normal(0.0, [0.04] * 3 + [0.0015] * 3), period_s=0.0005).start()
    host, port = box.address
    out = tmp_path / "bench.json"
    try:
        code = cli.main(["identify", "--ft-device", "ati-netft", "--ft-bus", f"{host}:{port}", "--poses", "3",
                         "--out", str(out)])
    finally:
        box.close()
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and not out.exists()
    assert "the wrench did not follow the poses" in err and "check that the arm moves this sensor" in err
