"""One contract for every arm plug-in, run on the simulated UR5 (MuJoCo) and on the ur-rtde
adapter against a simulated UR controller on loopback (:class:`forcelfd.devices.rtde.
SimURController`: RTDE, dashboard and script ports, ur_rtde's control-script handshake
emulated) and, behind a flag, on a real controller (as python-can's back-to-back tests do):

    FORCELFD_HW_UR=192.168.1.10 python -m pytest tests/test_arm_contract.py -k hardware

The hardware leg moves the arm: the wrist joint by at most 0.05 rad and back, slowly."""

import os
import time

import numpy as np
import pytest

from forcelfd.errors import ConfigError, DataError, DeviceError
from forcelfd.registry import ARMS
from forcelfd.robot import load_arm

Q0 = np.array([0.1, -1.4, 1.5, -1.6, -1.57, 0.2])


class _SimUR5:
    """sim-ur5: the MuJoCo UR5; time passes by stepping the world."""

    name = "sim-ur5"

    def __enter__(self):
        from forcelfd.tasks.world import build_world

        self.world = build_world()
        self.world.reset(Q0)
        self.arm = ARMS.load("sim-ur5").open(self.world, None, None)
        self.dq_max = self.arm.dq_max
        self.first_dt = self.world.timestep_ns * 1e-9  # the first command may move one step's worth
        return self

    def advance(self, seconds: float) -> None:
        self.world.step(max(1, round(seconds / (self.world.timestep_ns * 1e-9))))

    def __exit__(self, *exc):
        self.arm.disconnect()


class _URSim:
    """ur-rtde: the adapter through ur_rtde, the controller simulated in another process."""

    name = "ur-rtde"
    _n = 0

    def __enter__(self):
        pytest.importorskip("rtde_receive", reason='ur_rtde is not installed (pip install "forcelfd[ur]")')
        from forcelfd.devices.rtde import ControllerProcess

        _URSim._n += 1  # ur_rtde's ports are fixed: each controller on its own loopback address
        host = f"127.0.{os.getpid() % 250 + 1}.{_URSim._n % 250 + 2}"
        self.ctrl = ControllerProcess(host=host, q0=Q0.tolist(), wrench_tcp=[1.0, -2.0, 3.0, 0.1, -0.2, 0.3]).start()
        self.arm = ARMS.load("ur-rtde").open(None, None, None, bus=host)
        self.dq_max = self.arm.dq_max
        self.first_dt = 0.008  # one servoJ period of the (CB3) controller
        return self

    def advance(self, seconds: float) -> None:
        time.sleep(seconds)

    def __exit__(self, *exc):
        self.arm.disconnect()
        self.summary = self.ctrl.close()


@pytest.fixture(scope="module", autouse=True)
def _register():
    import tomllib
    from pathlib import Path

    meta = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    for name, target in meta["project"]["entry-points"]["forcelfd.arms"].items():
        if name not in ARMS.names():  # not reinstalled since the entry point was added
            ARMS.register(name, target)


@pytest.fixture(params=[_SimUR5, _URSim], ids=lambda c: c.name)
def sim(request):
    with request.param() as s:
        yield s


def test_every_arm_plugin_is_an_entry_point():
    for name in ("sim-ur5", "ur-rtde"):
        plugin = ARMS.load(name)
        assert plugin.kind == "arm" and plugin.name == name


def test_contract_connect_read_command_disconnect(sim):
    arm = sim.arm
    assert not arm.is_connected
    arm.connect()
    arm.connect()  # idempotent
    assert arm.is_connected
    s = arm.read()
    assert s.q.shape == (6,) and s.dq.shape == (6,) and not s.stale
    np.testing.assert_allclose(s.q, Q0, atol=1e-3)  # the known start pose (MuJoCo's servos sag 6e-5 rad)
    # a target nearby is reached, and every command sent keeps the speed limit
    target = Q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.04])
    sent_prev, t_prev = Q0, None
    for _ in range(150):
        t = time.monotonic_ns()
        sent = arm.command(target)
        if t_prev is None:
            dt = sim.first_dt
        elif sim.name == "sim-ur5":
            dt = sim.world.timestep_ns * 1e-9 * 2  # two world steps per iteration
        else:
            dt = (t - t_prev) * 1e-9 + 1e-3  # (+1 ms: our clock read around the arm's)
        assert np.all(np.abs(sent - sent_prev) <= sim.dq_max * dt + 1e-12)
        sent_prev, t_prev = sent, t
        sim.advance(2e-3)
    sim.advance(0.2)
    np.testing.assert_allclose(sent, target, atol=1e-9)
    np.testing.assert_allclose(arm.read().q, target, atol=2e-3)
    arm.disconnect()
    arm.disconnect()
    assert not arm.is_connected


def test_contract_limits_and_bad_targets(sim):
    arm = sim.arm
    arm.connect()
    model = load_arm()
    far = Q0.copy()
    far[5] = 100.0  # beyond the joint range: clamped to it, and rate-limited on the way
    sent = arm.command(far)
    assert sent[5] <= model.q_upper[5] and 0 < sent[5] - Q0[5] <= sim.dq_max[5] * sim.first_dt * (1 + 1e-9)
    np.testing.assert_allclose(sent[:5], Q0[:5], atol=1e-12)
    with pytest.raises(DataError):
        arm.command(np.full(6, np.nan))
    with pytest.raises(DataError):
        arm.command(np.zeros(5))
    arm.disconnect()


def test_ur_tcp_wrench_and_the_controller_saw_the_handshake():
    with _URSim() as s:
        s.arm.connect()
        np.testing.assert_allclose(s.arm.tcp_wrench(), [1.0, -2.0, 3.0, 0.1, -0.2, 0.3])
        for _ in range(20):
            s.arm.command(Q0 + 0.01)
            time.sleep(0.002)
    summary = s.summary
    # ur_rtde's control interface: protocol 2, version, outputs, its input recipes, start;
    # the adapter's model check on the dashboard; the control script uploaded; servoJ (11)
    # streamed, then servoStop (16) and the script stopped (255)
    assert summary["requests"][:4] == [86, 118, 79, 83]
    assert summary["dashboard"][:2] == ["get robot model", "PolyscopeVersion"] and summary["scripts"] == 1
    cmds = summary["script_commands"]
    assert cmds.count(11) >= 20 and cmds[-2:] == [16, 255], cmds[-5:]
    assert summary["runtime_state"] == 1  # the script ended at disconnect


def test_ur_refused_connection_and_missing_address_are_one_line():
    pytest.importorskip("rtde_receive")
    from forcelfd.devices.ur_arm import URArm, URArmConfig

    arm = URArm(URArmConfig(host="127.0.0.1", frequency_hz=500.0))  # nothing listens on 30004 there
    with pytest.raises(DeviceError, match="could not connect.*remote control") as err:
        arm.connect()
    assert "\n" not in str(err.value) and not arm.is_connected
    with pytest.raises(ConfigError, match="--arm-bus"):
        ARMS.load("ur-rtde").open(None, None, None)
    with pytest.raises(ConfigError, match="servoJ"):
        URArmConfig(gain=5.0)


def test_ur_controller_not_in_remote_control_is_one_line():
    pytest.importorskip("rtde_receive")
    from forcelfd.devices.rtde import ControllerProcess
    from forcelfd.devices.ur_arm import URArm, URArmConfig

    host = f"127.0.{os.getpid() % 250 + 1}.1"
    # an e-series (a CB3 has no remote control) whose dashboard answers "false"
    with ControllerProcess(host=host, version=(5, 11, 1, 108318), remote_control=False):
        arm = URArm(URArmConfig(host=host, allow_other_model=True))
        with pytest.raises(DeviceError, match="enable remote control") as err:
            arm.connect()
    assert "\n" not in str(err.value) and not arm.is_connected


def test_ur_other_than_a_cb3_ur5_is_refused_unless_allowed():
    """The arm model is the CB3 UR5's URDF: a UR5e (PolyScope 5) is refused in one line, and read
    (at its 500 Hz) only with allow_other_model."""
    pytest.importorskip("rtde_receive")
    from forcelfd.devices.rtde import ControllerProcess
    from forcelfd.devices.ur_arm import URArm, URArmConfig

    host = f"127.0.{os.getpid() % 250 + 1}.240"
    with ControllerProcess(host=host, version=(5, 11, 1, 108318), q0=Q0.tolist()):
        arm = URArm(URArmConfig(host=host))
        with pytest.raises(ConfigError, match="UR5e .*kinematics would be wrong") as err:
            arm.connect()
        assert "\n" not in str(err.value) and not arm.is_connected
        arm = URArm(URArmConfig(host=host, control=False, allow_other_model=True))
        with arm:
            assert arm.servo_time_s == 0.002 and arm.polyscope_major == 5
            s0 = arm.read()
            time.sleep(0.02)
            s1 = arm.read()
        np.testing.assert_allclose(s1.q, Q0, atol=1e-12)
        assert not s1.stale and s1.t_ns > s0.t_ns


HW = os.environ.get("FORCELFD_HW_UR")


@pytest.mark.skipif(not HW, reason="FORCELFD_HW_UR=HOST runs the contract on a real UR controller")
def test_hardware_ur_reads_and_moves_the_wrist_slowly():
    from forcelfd.devices.ur_arm import URArm, URArmConfig

    with URArm(URArmConfig(host=HW, velocity_limit_fraction=0.05)) as arm:
        states = []
        for _ in range(500):
            states.append(arm.read())
            time.sleep(0.002)
        assert sum(not s.stale for s in states) > 490
        assert all(np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.dq)) for s in states)
        q0 = states[-1].q
        for target in (q0 + [0, 0, 0, 0, 0, 0.05], q0):
            for _ in range(1500):  # 3 s at 500 Hz
                arm.command(target)
                time.sleep(0.002)
            assert np.max(np.abs(arm.read().q - target)) < 0.01
        assert np.all(np.isfinite(arm.tcp_wrench()))
