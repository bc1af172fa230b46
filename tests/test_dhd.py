"""The Force Dimension haptic plug-in (``forcedimension``, forcedimension-core over the vendor's
DHD SDK).  The SDK's library (libdrd) is not on PyPI and no device is here, so what runs here is
the one-line error without it (through the plug-in and through ``forcelfd teleop``), the
configuration and the output limits the driver keeps; with a device and its SDK:

    FORCELFD_HW_DHD=usb python -m pytest tests/test_dhd.py -k hardware

(the handle is read 1000 times, then a 1 N force is sent along +z for 0.5 s, then zero: hold
the handle lightly)."""

import math
import os
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcelfd import cli
from forcelfd.devices.dhd import NOT_INSTALLED, DHDConfig, DHDHaptic, limit_wrench_step
from forcelfd.devices.haptic import clamp_wrench
from forcelfd.errors import ConfigError
from forcelfd.registry import HAPTIC_DEVICES
from forcelfd.rendering import RenderConfig


def _sdk_loads() -> bool:
    try:
        from forcedimension_core import dhd  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture(scope="module", autouse=True)
def _register():
    if "forcedimension" not in HAPTIC_DEVICES.names():  # not reinstalled since the entry point was added
        HAPTIC_DEVICES.register("forcedimension", "forcelfd.devices.plugins:FORCEDIMENSION")


@pytest.mark.skipif(_sdk_loads(), reason="the DHD SDK is installed here: its absence cannot be shown")
def test_without_the_sdk_connect_is_one_line():
    h = HAPTIC_DEVICES.load("forcedimension").open("usb", None, None, render=RenderConfig())
    with pytest.raises(ConfigError) as err:
        h.connect()
    msg = str(err.value)
    assert msg == NOT_INSTALLED and "\n" not in msg and "not on PyPI" in msg and not h.is_connected


def test_without_the_bindings_connect_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "forcedimension_core", None)  # as if not pip-installed
    with pytest.raises(ConfigError, match='pip install "forcelfd\\[forcedimension\\]"'):
        DHDHaptic().connect()


@pytest.mark.skipif(_sdk_loads(), reason="the DHD SDK is installed here: its absence cannot be shown")
def test_teleop_without_the_sdk_exits_with_one_line(tmp_path, capsys):
    out = tmp_path / "s.mcap"
    code = cli.main(["teleop", "--realtime", "--haptic-device", "forcedimension", "--haptic-bus", "usb",
                     "--demos", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "libdrd" in err and not out.exists()


def test_config_parse_and_renderer_limits():
    assert DHDConfig.parse("usb").device_index is None and DHDConfig.parse("usb:1").device_index == 1
    with pytest.raises(ConfigError, match="usb:INDEX"):
        DHDConfig.parse("socketcan:can0")
    with pytest.raises(ConfigError):
        HAPTIC_DEVICES.load("forcedimension").open("usb", object(), None)  # a CAN bus given
    r = RenderConfig(max_force_n=8.0, max_torque_nm=0.1, max_force_rate_n_s=400.0, max_torque_rate_nm_s=5.0)
    h = HAPTIC_DEVICES.load("forcedimension").open("usb:2", None, None, render=r)
    c = h.config
    assert (c.device_index, c.force_limit_n, c.torque_limit_nm) == (2, 8.0, 0.1)
    assert c.force_step_n == pytest.approx(0.4) and c.torque_step_nm == pytest.approx(0.005)


def test_pipelined_halves_need_a_connection_and_a_request():
    from forcelfd.errors import DeviceError

    h = DHDHaptic()
    assert not h.pending
    with pytest.raises(DeviceError, match="not connected"):
        h.request()
    with pytest.raises(DeviceError, match="without request"):
        h.collect()


_vec = st.lists(st.floats(-50, 50), min_size=6, max_size=6)


@settings(max_examples=300, deadline=None)
@given(_vec, _vec, st.floats(0.01, 5), st.floats(1e-4, 0.1))
def test_output_limits_hold_whatever_is_asked(wrench, previous, fstep, tstep):
    """What the driver sends: within the norm limits (clamp_wrench, the CAN driver's) and
    within a step of the previous command, which is itself within the limits."""
    prev, _ = clamp_wrench(previous, 12.0, 0.15)
    clamped, _ = clamp_wrench(wrench, 12.0, 0.15)
    sent = limit_wrench_step(clamped, prev, fstep, tstep)
    assert math.hypot(*sent[:3]) <= 12.0 * (1 + 1e-12) and math.hypot(*sent[3:]) <= 0.15 * (1 + 1e-12)
    assert math.dist(sent[:3], prev[:3]) <= fstep * (1 + 1e-9) and math.dist(sent[3:], prev[3:]) <= tstep * (1 + 1e-9)
    if math.dist(clamped[:3], prev[:3]) <= fstep:  # within a step: sent as asked
        assert sent[:3] == pytest.approx(clamped[:3])


HW = os.environ.get("FORCELFD_HW_DHD")


@pytest.mark.skipif(not HW, reason="FORCELFD_HW_DHD=usb[:INDEX] runs the contract on a Force Dimension device")
def test_hardware_reads_and_renders():
    with HAPTIC_DEVICES.load("forcedimension").open(HW, None, None, render=RenderConfig()) as h:
        states = [h.read() for _ in range(1000)]
        good = [s for s in states if not s.stale]
        assert len(good) > 990
        assert all(np.all(np.isfinite(s.p_device_handle)) and np.abs(s.p_device_handle).max() < 0.5 for s in good)
        assert all(np.allclose(s.R_device_handle @ s.R_device_handle.T, np.eye(3), atol=1e-3) for s in good)
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            sent = h.send_force(np.array([0, 0, 1.0, 0, 0, 0]))
            h.read()
        np.testing.assert_allclose(sent, [0, 0, 1.0, 0, 0, 0], atol=1e-9)
        big = h.send_force(np.array([0, 0, 100.0, 0, 0, 0]))  # one step from 1 N, never the 100 N
        assert big[2] <= 1.0 + h.config.force_step_n + 1e-9
        for _ in range(200):
            h.send_force(np.zeros(6))
