"""``forcelfd identify --arm ur-rtde --arm-bus HOST`` with a Net F/T on the arm's wrist: the
whole lab procedure over the real protocols, on a simulated bench on loopback (one spawned
process: a :class:`forcelfd.devices.rtde.SimURController` that ur_rtde drives, and a
:class:`forcelfd.devices.netft.SimNetFT` reading a known payload at that controller's joints,
through Pinocchio's regressor).  The payload is recovered from what the arm's moves made the
sensor read."""

import json
import os

import numpy as np
import pytest

from forcelfd import cli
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


def test_identify_on_a_ur_arm_recovers_the_payload(tmp_path, capsys):
    from forcelfd.devices.rtde import ControllerProcess

    host = f"127.0.{os.getpid() % 250 + 1}.251"
    out = tmp_path / "box.json"
    bench = ControllerProcess(host=host, q0=HOME, netft={"mass_kg": MASS, "com_sensor_m": COM.tolist(),
                                                         "bias": BIAS.tolist()})
    with bench:
        fhost, fport = bench.netft_address
        code = cli.main(["identify", "--ft-device", "ati-netft", "--ft-bus", f"{fhost}:{fport}", "--arm", "ur-rtde",
                         "--arm-bus", host, "--out", str(out), "--json"])
        res = json.loads(capsys.readouterr().out)
    assert code == 0 and out.exists()
    assert res["mass_kg"] == pytest.approx(MASS, rel=0.01)
    np.testing.assert_allclose(res["com_sensor_m"], COM, atol=2e-3)
    np.testing.assert_allclose(res["bias"][:3], BIAS[:3], atol=0.05)
    np.testing.assert_allclose(res["bias"][3:], BIAS[3:], atol=3e-3)
    arm = res["devices"]["arm"]
    assert arm["name"] == "ur-rtde" and arm["bus"] == host
    cmds = bench.summary["script_commands"]
    assert cmds.count(11) > 1000 and cmds[-1] == 255  # servoJ streamed through the poses, the script ended


def test_arm_bus_needs_the_hardware_sensor(tmp_path, capsys):
    code = cli.main(["identify", "--arm", "ur-rtde", "--arm-bus", "127.0.0.1", "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--ft-bus" in err
