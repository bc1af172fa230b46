"""``forcelfd identify`` and ``forcelfd teleop`` with ``--arm ur-rtde --arm-bus HOST`` and a Net
F/T on the arm's wrist: the lab procedure over the real protocols, on a simulated bench on loopback (one spawned
process: a :class:`forcelfd.devices.rtde.SimURController` that ur_rtde drives, and a
:class:`forcelfd.devices.netft.SimNetFT` reading a known payload at that controller's joints,
through Pinocchio's regressor).  The payload is recovered from what the arm's moves made the
sensor read."""

import os

import numpy as np
import pytest

from forcelfd import cli
from forcelfd.calibrate import load_payload
from forcelfd.registry import ARMS, FT_SENSORS

pytest.importorskip("rtde_receive", reason='ur_rtde is not installed (pip install "forcelfd[ur]")')

MASS, COM = 0.563, np.array([0.004, -0.006, 0.062])
BIAS = np.array([0.3, -0.2, 0.15, 0.01, -0.02, 0.005])
HOME = [1.5707963267948966, -1.5707963267948966, 1.5707963267948966, 0.0, 1.5707963267948966, -1.5707963267948966]


@pytest.fixture(scope="module", autouse=True)
def _registered():
    for reg, name, target in ((ARMS, "ur-rtde", "forcelfd.devices.plugins:UR_RTDE"),
                              (FT_SENSORS, "ati-netft", "forcelfd.devices.plugins:ATI_NETFT")):
        if name not in reg.names():  # the entry points before a reinstall
            reg.register(name, target)


@pytest.fixture(scope="module")
def bench():
    from forcelfd.devices.rtde import ControllerProcess

    host = f"127.0.{os.getpid() % 250 + 1}.251"
    b = ControllerProcess(host=host, q0=HOME, netft={"mass_kg": MASS, "com_sensor_m": COM.tolist(),
                                                      "bias": BIAS.tolist()})
    with b:
        yield b


@pytest.fixture(scope="module")
def identified(bench, tmp_path_factory):
    fhost, fport = bench.netft_address
    out = tmp_path_factory.mktemp("ur") / "box.json"
    code = cli.main(["identify", "--ft-device", "ati-netft", "--ft-bus", f"{fhost}:{fport}", "--arm", "ur-rtde",
                     "--arm-bus", bench.host, "--out", str(out), "--json"])
    return code, out


def test_identify_on_a_ur_arm_recovers_the_payload(bench, identified, capsys):
    code, out = identified
    assert code == 0 and out.exists()
    got = load_payload(out)
    assert got.params.mass_kg == pytest.approx(MASS, rel=0.01)
    np.testing.assert_allclose(got.params.com_sensor_m, COM, atol=2e-3)
    np.testing.assert_allclose(got.params.bias[:3], BIAS[:3], atol=0.05)
    np.testing.assert_allclose(got.params.bias[3:], BIAS[3:], atol=3e-3)
    arm = got.summary["devices"]["arm"]
    assert arm["name"] == "ur-rtde" and arm["bus"] == bench.host


def test_teleop_drives_the_ur_arm_and_records_its_joints(bench, identified, tmp_path):
    from forcelfd.session import SessionReader

    _, payload = identified
    fhost, fport = bench.netft_address
    out = tmp_path / "ur.mcap"
    code = cli.main(["teleop", "--realtime", "--ft-device", "ati-netft", "--ft-bus", f"{fhost}:{fport}",
                     "--arm", "ur-rtde", "--arm-bus", bench.host, "--payload", str(payload), "--demos", "1",
                     "--max-demo-s", "0.3", "--out", str(out)])
    assert code == 0
    r = SessionReader(out)
    rec = r.records
    arm = r.metadata["devices"]["arm"]
    assert len(rec) > 0 and arm["bus"] == bench.host and "ur_rtde" in arm["kind"]
    # what was recorded is the controller's arm: the session starts where the identification left it
    # (its last pose, at rest), not at the simulated world's start
    last_pose = np.array(load_payload(payload).summary["poses"][-1])
    np.testing.assert_allclose(rec["q"][0], last_pose, atol=1e-4)
    assert np.max(np.abs(last_pose - HOME)) > 0.1
    summary = bench.close()
    assert summary["script_commands"].count(11) > 1000 and summary["script_commands"][-1] == 255


def test_arm_bus_needs_the_hardware_sensor(tmp_path, capsys):
    code = cli.main(["identify", "--arm", "ur-rtde", "--arm-bus", "127.0.0.1", "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--ft-bus" in err
    code = cli.main(["identify", "--ft-device", "ati-netft", "--ft-bus", "127.0.0.1", "--arm", "sim-ur5", "--arm-bus",
                     "127.0.0.1", "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "takes no --arm-bus" in err and not (tmp_path / "p.json").exists()
