"""The renderer's force clamp and rate limit hold at the haptic device's output (issue 26), for
any renderer a teaching session is given, not only the default one: the driver a session opens
takes the renderer's limits (``forcelfd.app.teach.open_haptic``), so whatever reaches it (the
renderer's output, or any other command) leaves on the bus within them.

The frames are read back from the python-can virtual bus by a second bus on the session's
channel and decoded with the protocol's codec; nothing is replaced.  The sessions run on that
bus (``serviced_link="virtual"``, the reference link; the default linked pair carries the same
frames in the same order, tests/test_replay_speed.py).
"""

from __future__ import annotations

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from forcelfd.app.teach import TeachConfig, TeachSession
from forcelfd.devices import haptic
from forcelfd.rendering import RenderConfig

# tighter than the defaults (12 N, 0.15 N m, 0.5 N and 0.01 N m per cycle) everywhere, so a
# driver left at its defaults breaks every bound below
RENDER = RenderConfig(force_scale=4.0, max_force_n=5.0, max_torque_nm=0.08, max_force_rate_n_s=150.0,
                      max_torque_rate_nm_s=4.0)
STEP_N, STEP_NM = RENDER.max_force_rate_n_s * RENDER.dt_s, RENDER.max_torque_rate_nm_s * RENDER.dt_s
TOL = 1e-9  # the decode's float rounding (counts times 0.02 N)


class Sniffer:
    """Every RPDO1 frame (the force command) on a session's haptic channel, decoded."""

    def __init__(self, session: TeachSession):
        bus = session.haptic.config.bus
        self.bus = can.Bus(interface="virtual", channel=bus.channel, receive_own_messages=False)
        self.rpdo1 = haptic.cob_ids(session.haptic.config.node_id)["rpdo1"]

    def frames(self) -> list[np.ndarray]:
        out = []
        while (msg := self.bus.recv(0)) is not None:
            if msg.arbitration_id == self.rpdo1:
                out.append(haptic.decode_wrench(msg.data)[0])
        return out

    def close(self) -> None:
        self.bus.shutdown()


def check_frames(frames, commands=None) -> None:
    """Each frame within the renderer's clamp; each step from the frame before within its rate
    limit, except a step to zero (``commands``: what was asked, to tell zero from a step)."""
    prev = np.zeros(6)
    for k, f in enumerate(frames):
        assert np.linalg.norm(f[:3]) <= RENDER.max_force_n + TOL, (k, f)
        assert np.linalg.norm(f[3:]) <= RENDER.max_torque_nm + TOL, (k, f)
        if np.any(f) or (commands is not None and np.any(commands[k])):
            assert np.linalg.norm(f[:3] - prev[:3]) <= STEP_N + TOL, (k, prev, f)
            assert np.linalg.norm(f[3:] - prev[3:]) <= STEP_NM + TOL, (k, prev, f)
        prev = f


@pytest.fixture(scope="module")
def session():
    with TeachSession(TeachConfig(seed=0, render=RENDER, serviced_link="virtual")) as s:
        yield s


@pytest.fixture(scope="module")
def sniffer(session):
    sn = Sniffer(session)
    yield sn
    sn.close()


def test_the_session_drives_the_device_with_its_renderers_limits(session):
    c = session.haptic.config
    assert (c.force_limit_n, c.torque_limit_nm) == (RENDER.max_force_n, RENDER.max_torque_nm)
    assert c.force_step_n == pytest.approx(STEP_N) and c.torque_step_nm == pytest.approx(STEP_NM)
    assert session.loop.haptic is session.haptic


_wrench = st.tuples(*[st.floats(-60, 60)] * 3, *[st.floats(-1, 1)] * 3)
_zero = st.just((0.0,) * 6)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_wrench | _zero, min_size=2, max_size=60))
@example([(20.0, 0, 0, 0, 0.5, 0)] * 50)  # far past both clamps, held: the rate limit climbs to them
@example([(20.0, 0, 0, 0, 0, 0), (-20.0, 0, 0, 0, 0, 0)] * 30)  # reversals each cycle
def test_any_command_leaves_on_the_bus_within_the_renderers_clamp_and_rate_limit(session, sniffer, commands):
    """Commands that are not the renderer's (past its clamp, reversing each cycle): the device's
    own clamp and rate limit, the renderer's, still hold on the bus."""
    session.haptic.send_force(np.zeros(6))  # each example starts from zero (sent at once)
    sniffer.frames()
    sent = [session.haptic.send_force(np.array(w)) for w in commands]
    frames = sniffer.frames()
    assert len(frames) == len(commands)  # one frame per command
    np.testing.assert_allclose(frames, sent, atol=TOL)  # send_force returns what went out
    check_frames(frames, commands)


def test_a_recorded_demonstration_keeps_the_limits_on_the_bus(tmp_path):
    """End to end: the loop's own output over a demonstration, rendered 4x so the clamp binds."""
    with TeachSession(TeachConfig(seed=1, render=RENDER, serviced_link="virtual"), out=tmp_path / "s.mcap") as s:
        sn = Sniffer(s)
        try:
            s.record(1, max_cycles=2500)
            frames = sn.frames()
        finally:
            sn.close()
    assert len(frames) >= 2500
    check_frames(frames)
    norms = np.linalg.norm(np.array(frames)[:, :3], axis=1)
    assert norms.max() > RENDER.max_force_n - 0.1  # not vacuous: the clamp was reached
