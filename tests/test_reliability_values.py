"""Values, bounds and safety at the device (issue 26): what a file, a driver or the machine can
make the program do.

- policy and payload files: non-finite literals, nesting, wrong types and implausible values
  are one line naming the field, never another exception;
- the force on the haptic bus (the frames the simulated node receives, decoded) never exceeds
  the renderer's clamp nor steps by more than its rate limit;
- sensor faults: a dead bridge and an absurd reading are supervisor events with the force zero;
- ``forcelfd inspect`` on a FIFO is one line; the device process dies with its parent.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time

import can
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from forcelfd.calibrate import IdentifiedPayload
from forcelfd.devices import ATIFTDriver, ATIFTConfig, HapticConfig, HapticDriver, haptic, serviced_ft, serviced_haptic
from forcelfd.errors import ConfigError, PolicyError
from forcelfd.ftcal import FTCalibration
from forcelfd.payload import PayloadParams
from forcelfd.policy import Policy
from forcelfd.rendering import ForceRenderer, RenderConfig
from forcelfd.safety import Flag, State
from procs import children, running
from test_policy import _policy, _pouring_policy, _rewrite, one_policy_error

_channels = itertools.count()


# --------------------------------------------------------------------------- policy files


def _with_literal(path, where, value):
    """Put ``value`` (NaN, inf: written as JSON's missing literals) at ``where`` in the file."""
    doc = json.loads(path.read_text())
    *keys, last = where
    target = doc
    for k in keys:
        target = target[k]
    target[last] = value
    path.write_text(json.dumps(doc, allow_nan=True))


def _nested(depth: int) -> str:
    return "[" * depth + "]" * depth


@pytest.mark.parametrize("damage, message", [
    # literals JSON has not (Python's json reads them): named, not a ValueError from the checksum
    (lambda p: _with_literal(p, ("rate_hz",), float("nan")), r"field 'rate_hz' is nan"),
    (lambda p: _with_literal(p, ("hmm", "covars", 1, 2, 3), float("inf")), r"field 'hmm.covars\[1\]\[2\]\[3\]' is inf"),
    (lambda p: p.write_text(p.read_text().replace('"rate_hz": 50.0', '"rate_hz": 1e400')), r"'rate_hz' is inf"),
    # nesting: 200k deep (the parser's RecursionError) and 100 deep (below it, above the bound)
    (lambda p: p.write_text(p.read_text()[:-2] + ', "deep": ' + _nested(200_000) + "}"), "nested more than 64"),
    (lambda p: p.write_text(p.read_text()[:-2] + ', "deep": ' + _nested(100) + "}"), "nested more than 64 .*deep"),
    # a bool is no index (Python's True is 1: the file loaded and failed in the trial)
    (lambda p: _rewrite(p, lambda d: d["inputs"]["sources"][0].__setitem__(1, True)), "inputs.sources"),
    (lambda p: _rewrite(p, lambda d: d["hmm"]["covars"][1][5].__setitem__(5, -0.3)),
     r"'hmm.covars': state 1 has a variance of -0.3 for 'dq3'"),
    (lambda p: _rewrite(p, lambda d: d["hmm"]["covars"][2][0].__setitem__(4, d["hmm"]["covars"][2][0][4] + 0.5)),
     "state 2 is not symmetric"),
    (lambda p: _rewrite(p, lambda d: (d["hmm"]["covars"][0][0].__setitem__(1, 10.0),
                                      d["hmm"]["covars"][0][1].__setitem__(0, 10.0))), "state 0 is not positive definite"),
    # outputs no joint reaches (1.7e308 was clamped to the limits and looked like motion)
    (lambda p: _rewrite(p, lambda d: d["outputs"]["mean"].__setitem__(0, 1.7e308)),
     r"'outputs.mean' gives output 'dq1' a value of 1.7e\+308, beyond any joint's range"),
    (lambda p: _rewrite(p, lambda d: d["hmm"]["means"][2].__setitem__(4, 1e308)), r"'hmm.means' gives output 'dq2'"),
    (lambda p: _rewrite(p, lambda d: d["outputs"]["scale"].__setitem__(5, 1e300)), r"'outputs.scale' gives output 'dq6'"),
    (lambda p: _rewrite(p, lambda d: d["hmm"]["covars"][3][8].__setitem__(8, 1e6)),
     r"'hmm.covars' gives output 'dq6' a standard deviation"),
    (lambda p: _rewrite(p, lambda d: d.update(features=[1, 2])), r"field 'features' has the wrong type \(list"),
    (lambda p: _rewrite(p, lambda d: d["hmm"].update(means=[["1.5"] * 9] * 4)), "'hmm.means' is not a numeric array"),
])
def test_a_bad_policy_value_is_one_policy_error_naming_the_field(tmp_path, rng, damage, message):
    path = _policy(rng).save(tmp_path / "p.json")
    damage(path)
    one_policy_error(path, message)


def test_the_output_range_of_a_policy_is_bounded_by_the_joints(tmp_path, rng):
    path = _pouring_policy(rng).save(tmp_path / "p.json")
    _rewrite(path, lambda d: d["outputs"].update(range=[[-1.7e308] * 6, [1.7e308] * 6]))
    one_policy_error(path, r"'outputs.range' gives output 'q1_next' a value of -1.7e\+308")


def test_a_policy_dict_with_nan_is_a_policy_error_not_a_value_error(rng):
    doc = _policy(rng).to_dict()
    doc["rate_hz"] = float("nan")
    with pytest.raises(PolicyError, match="NaN, Infinity or nesting"):
        Policy.from_dict(doc)


def test_real_policy_values_pass_the_checks(tmp_path, rng):
    """The checks hold for what training writes: hmmlearn's covariances are symmetric to
    rounding and positive definite (min_covar), outputs are joint quantities."""
    for p in (_policy(rng), _pouring_policy(rng), _policy(rng, "gmr")):
        q = Policy.load(p.save(tmp_path / "p.json"))
        assert np.array_equal(q.covars, p.covars)


# --------------------------------------------------------------------------- payload files


def _payload_file(tmp_path, edit=None, text_edit=None):
    ident = IdentifiedPayload(params=PayloadParams.from_inertia(0.6, [0.0, 0.01, 0.05], bias=[0.4, -0.8, 0.1, 0, 0, 0]),
                              host_bias_gauges=np.array([310.0, -205, 150, -95, 240, -60]), sensor_serial="FTSIM001",
                              summary={"task": "ball-in-box"})
    path = ident.save(tmp_path / "payload.json")
    if edit is not None:
        d = json.loads(path.read_text())
        edit(d)
        path.write_text(json.dumps(d, allow_nan=True))
    if text_edit is not None:
        path.write_text(text_edit(path.read_text()))
    return path


def _scale_mass(d, kg):
    pi = d["params"]["pi"]
    k = kg / pi[0]
    d["params"]["pi"] = [x * k for x in pi]


@pytest.mark.parametrize("edit, text_edit, message", [
    (lambda d: _scale_mass(d, 1e6), None, r"payload mass 1e\+06 kg is implausible .*UR5 is rated for 5 kg"),
    (lambda d: _scale_mass(d, 50.5), None, r"payload mass 50.5 kg is implausible"),
    (lambda d: d["params"]["pi"].__setitem__(3, 0.6 * 12.0), None, r"centre of mass 12 m .* implausible"),
    (lambda d: d["params"]["bias"].__setitem__(2, float("-inf")), None, r"field 'params.bias\[2\]' is -inf"),
    (None, lambda t: t[:-2] + ', "deep": ' + _nested(200_000) + "}", "nested more than 64"),
    (lambda d: d["sensor"]["host_bias_gauges"].__setitem__(0, 1e9), None, r"host_bias_gauges must be 6 gauge readings"),
    (lambda d: d["params"].update(pi=[10**400] + [0] * 9), None, "not valid JSON|not numbers"),
])
def test_a_bad_payload_value_is_one_line(tmp_path, edit, text_edit, message):
    path = _payload_file(tmp_path, edit, text_edit)
    with pytest.raises(ConfigError, match=message) as info:
        IdentifiedPayload.load(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_a_bias_beyond_the_sensor_range_is_refused_when_the_sensor_is_known(tmp_path):
    """The file's bias is relative to its host tare; with the sensor's calibration (this
    session's tare) it is a wrench, and beyond the sensor's rated range it is none."""
    cal = FTCalibration()
    host = np.array([310.0, -205, 150, -95, 240, -60])
    good = IdentifiedPayload.load(_payload_file(tmp_path))
    assert np.allclose(good.params_for(cal, host).bias, good.params.bias, atol=1e-12)
    bad = IdentifiedPayload.load(_payload_file(tmp_path, lambda d: d["params"]["bias"].__setitem__(2, 1e9)))
    with pytest.raises(ConfigError, match=r"bias Fz 1e\+09 N is beyond the sensor's range \(240 N\)") as info:
        bad.params_for(cal, host)
    assert "\n" not in str(info.value) and "payload.json" in str(info.value)
    # a tare far from the one in the file shifts the bias past the range as well
    with pytest.raises(ConfigError, match="beyond the sensor's range"):
        good.params_for(cal, host + np.array([0, 0, 32000.0, 0, 0, 0]))


# --------------------------------------------------------------------------- the force on the bus


class HapticRig:
    """The renderer's output sent by the driver with its defaults (the renderer's limits) to the
    simulated node over a virtual bus; a second bus on the channel hears every frame."""

    def __init__(self):
        ch = f"reliability_haptic_{next(_channels)}"
        self.sbus, self.node = serviced_haptic(ch)
        self.sniffer = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        self.drv = HapticDriver(HapticConfig(), bus=self.sbus)
        self.drv.connect()
        self.rpdo1 = haptic.cob_ids(self.drv.config.node_id)["rpdo1"]

    def frames(self) -> list[np.ndarray]:
        """The wrenches of every RPDO1 frame on the bus since the last call, decoded."""
        out = []
        while (msg := self.sniffer.recv(0)) is not None:
            if msg.arbitration_id == self.rpdo1:
                out.append(haptic.decode_wrench(msg.data)[0])
        return out

    def close(self):
        self.drv.disconnect()
        self.sniffer.shutdown()
        self.sbus.shutdown()
        self.node.close()


@pytest.fixture(scope="module")
def haptic_rig():
    rig = HapticRig()
    yield rig
    rig.close()


RENDER = RenderConfig()
STEP_N, STEP_NM = RENDER.max_force_rate_n_s * RENDER.dt_s, RENDER.max_torque_rate_nm_s * RENDER.dt_s
TOL = 1e-9  # the decode's float rounding (counts times 0.02 N)

_wrench = st.tuples(*[st.floats(-60, 60)] * 3, *[st.floats(-1, 1)] * 3)
_cycle = st.tuples(_wrench, st.tuples(*[st.floats(-3.2, 3.2)] * 3), st.booleans())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_cycle, min_size=2, max_size=60))
@example([(((12 / 3**0.5,) * 3 + (0.0,) * 3), (0.0, 0.0, 0.0), True)] * 40)  # the clamp along a diagonal
@example([(((30.0, 0.0, 0.0, 0.0, 0.0, 0.0)), (0.0, 0.0, 0.0), True)] * 30
         + [(((-30.0, 5.0, 0.0, 0.0, 0.0, 0.0)), (0.0, 0.0, 0.0), True)] * 60)  # rate-limited reversals
def test_the_force_on_the_bus_keeps_the_renderers_clamp_and_rate_limit(haptic_rig, cycles):
    rig = haptic_rig
    rig.drv.send_force(np.zeros(6))  # every example starts from zero (sent at once)
    rig.frames()
    renderer = ForceRenderer(RENDER)
    rendered = []
    for w, rotvec, active in cycles:
        out = renderer.render(np.array(w), pin.exp3(np.array(rotvec)), active)
        rendered.append(out)
        rig.drv.send_force(out)
    frames = rig.frames()
    assert len(frames) == len(cycles)  # one frame per command, nothing lost
    assert np.array_equal(frames[-1], rig.node.applied)
    prev = np.zeros(6)
    for out, f in zip(rendered, frames):
        assert np.linalg.norm(f[:3]) <= RENDER.max_force_n + TOL and np.linalg.norm(f[3:]) <= RENDER.max_torque_nm + TOL
        if not np.any(out):
            assert not np.any(f)  # zero is zero at once
        else:
            assert np.linalg.norm(f[:3] - prev[:3]) <= STEP_N + TOL
            assert np.linalg.norm(f[3:] - prev[3:]) <= STEP_NM + TOL
        prev = f


def test_the_sent_force_never_exceeds_the_commanded_norm_when_the_step_allows(haptic_rig, rng):
    """Inward quantisation: held at any commanded wrench inside the clamp, the sent norm is at
    most the commanded one and within one count of it per component."""
    rig = haptic_rig
    for _ in range(200):
        w = np.concatenate([rng.normal(size=3) * 5, rng.normal(size=3) * 0.05])
        w[:3] *= min(1.0, 11.9 / np.linalg.norm(w[:3]))
        w[3:] *= min(1.0, 0.149 / np.linalg.norm(w[3:]))
        rig.drv.send_force(np.zeros(6))
        for _ in range(30):  # reach it in rate-limited steps
            sent = rig.drv.send_force(w)
        assert np.linalg.norm(sent[:3]) <= np.linalg.norm(w[:3]) * (1 + 1e-12)
        assert np.linalg.norm(sent[3:]) <= np.linalg.norm(w[3:]) * (1 + 1e-12)
        assert np.all(np.abs(sent - w) < [haptic.FORCE_SCALE] * 3 + [haptic.TORQUE_SCALE] * 3)


def test_the_driver_takes_the_renderers_limits():
    slow = RenderConfig(max_force_n=8.0, max_torque_nm=0.1, max_force_rate_n_s=200.0, max_torque_rate_nm_s=5.0)
    c = HapticConfig.for_renderer(slow)
    assert (c.force_limit_n, c.torque_limit_nm) == (8.0, 0.1)
    assert c.force_step_n == pytest.approx(0.2) and c.torque_step_nm == pytest.approx(0.005)
    d = HapticConfig()
    assert (d.force_limit_n, d.torque_limit_nm, d.force_step_n, d.torque_step_nm) == (12.0, 0.15, STEP_N, STEP_NM)
    with pytest.raises(ConfigError, match="two quantisation steps"):
        HapticConfig(force_step_n=0.05)


# --------------------------------------------------------------------------- sensor faults


def test_a_dead_bridge_is_flagged_by_the_driver_not_read_as_a_force():
    offset = np.array([310, -205, 150, -95, 240, -60])
    gauges = [offset]
    sbus, node = serviced_ft(f"reliability_ft_{next(_channels)}", gauge_source=lambda: gauges[0])
    drv = ATIFTDriver(ATIFTConfig(), bus=sbus)
    try:
        drv.connect()
        drv.tare(10)
        assert drv.read().ok
        gauges[0] = np.zeros(6)  # the bridge loses its supply
        s = drv.read()
        assert s.flags == ("dead_bridge",) and not s.ok and not s.stale
        # what it would have read through the tare: a phantom of minus the bias, several newtons
        assert np.linalg.norm(s.wrench_sensor[:3]) > 1.0
        gauges[0] = offset
        assert drv.read().ok
    finally:
        drv.disconnect()
        sbus.shutdown()
        node.close()


def _record(tmp_path, name, hook, cycles):
    from forcelfd.app.teach import TeachConfig, TeachSession
    from forcelfd.session import SessionReader

    path = tmp_path / f"{name}.mcap"
    with TeachSession(TeachConfig(seed=0), out=path) as s:
        inner = s.loop.on_cycle

        def on_cycle(loop, rec):
            hook(s, loop)
            inner(loop, rec)

        s.loop.on_cycle = on_cycle
        s.record(1, max_cycles=cycles)
    return SessionReader(path)


@pytest.fixture(scope="module")
def faulty_sessions(tmp_path_factory):
    """Two sessions of the simulated default: a dead bridge in cycles 600-619; a driver that
    reads 1e200 in cycles 650-654."""
    tmp = tmp_path_factory.mktemp("faults")
    zeros = np.zeros(6, dtype=np.int64)

    def dead(s, loop):
        if loop.tick.cycle == 599:
            s._real_source, s.ft_node.gauge_source = s.ft_node.gauge_source, lambda: zeros
        elif loop.tick.cycle == 619:
            s.ft_node.gauge_source = s._real_source

    def absurd(s, loop):  # the loop asks first and collects the F/T replies after the haptic read
        if loop.tick.cycle == 649:
            collect = s.loop.ft.collect

            def huge():
                sample = collect()
                sample.wrench_sensor = sample.wrench_sensor * 1e200
                return sample

            s.loop.ft.collect = huge
        elif loop.tick.cycle == 654:
            del s.loop.ft.collect  # the driver's own method again

    return _record(tmp, "dead", dead, 900), _record(tmp, "absurd", absurd, 900)


def _weight_held(rec, before: slice, after: slice) -> None:
    """The compensated force after a fault is what it was before: the ball's weight (the
    filter kept nothing of the fault)."""
    f = np.linalg.norm(rec["wrench_ext"][:, :3], axis=1)
    assert f[after].mean() == pytest.approx(f[before].mean(), rel=0.05)


def test_a_dead_bridge_is_a_supervisor_event_with_the_force_zero(faulty_sessions):
    r = faulty_sessions[0]
    rec = r.records
    dead = np.nonzero(~rec["gauges"].any(axis=1))[0]
    np.testing.assert_array_equal(dead, np.arange(600, 620))
    assert np.linalg.norm(rec["force_cmd_device"][599]) > 0.1  # the weight was rendered
    assert np.all(rec["force_cmd_device"][dead] == 0.0) and np.all(rec["supervisor_state"][dead] == State.FAULT)
    assert np.all(rec["supervisor_flags"][dead] == Flag.FT_STATUS)
    event, resumed = r.supervisor_events
    assert event.data["reasons"] == ["ft_status"] and event.data["ft_flags"] == ["dead_bridge"]
    assert resumed.data["state"] == "ok" and resumed.t_ns == rec["t_ns"][629]  # after 10 good cycles
    # the phantom (minus the bias, several newtons) is recorded raw but never filtered
    assert np.linalg.norm(rec["wrench_raw"][dead, :3] - rec["wrench_raw"][599, :3], axis=1).min() > 1.0
    assert np.all(rec["wrench_ext"][dead] == rec["wrench_ext"][599])
    _weight_held(rec, slice(100, 600), slice(700, 900))


def test_an_absurd_reading_is_a_supervisor_event_and_does_not_stay_in_the_filter(faulty_sessions):
    """1e200 from the driver: before, the renderer's norm overflowed and it sent zero silently;
    now the supervisor flags it (FT_RANGE), the force is zero in that cycle, and the reading
    never enters the filter: after the resume the force ramps back to the ball's weight."""
    rec = faulty_sessions[1].records
    bad = np.nonzero(np.abs(rec["wrench_raw"]).max(axis=1) > 1e100)[0]
    np.testing.assert_array_equal(bad, np.arange(650, 655))
    assert np.all(rec["force_cmd_device"][bad] == 0.0) and np.all(rec["supervisor_state"][bad] == State.FAULT)
    assert np.all(rec["supervisor_flags"][bad] == Flag.FT_RANGE)
    assert [e.data["reasons"] for e in faulty_sessions[1].supervisor_events] == [["ft_range"], []]
    assert np.all(np.isfinite(rec["wrench_ext"])) and np.abs(rec["wrench_ext"]).max() < 100
    _weight_held(rec, slice(100, 650), slice(700, 900))


# --------------------------------------------------------------------------- the command line, processes


def test_inspect_on_a_fifo_is_one_line_and_does_not_hang(tmp_path):
    fifo = tmp_path / "session.mcap"
    os.mkfifo(fifo)
    out = subprocess.run([sys.executable, "-m", "forcelfd", "inspect", str(fifo)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert out.stderr.strip() == f"forcelfd inspect: error: {fifo} is a FIFO, not a session file; " \
                                 "give an .mcap file written by forcelfd teleop"


_PARENT = """
import sys
from forcelfd.app.device_process import DeviceProcess
from forcelfd.app.teach import TeachConfig
from forcelfd.registry import get_task
c = TeachConfig(realtime=True, seed=0)
d = DeviceProcess(c, get_task(c.task).default_teleop())
print("ready", flush=True)
sys.stdin.read()
"""


@pytest.mark.parametrize("when", ["starting", "serving"])
def test_the_device_process_exits_within_a_second_of_its_parent_killed(when):
    """SIGKILL leaves no ``stop``: the device process watches its parent from its first line
    (before it imports MuJoCo and builds the world, seconds) and exits on its own."""
    parent = subprocess.Popen([sys.executable, "-c", _PARENT], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)
    child = None
    try:
        deadline = time.monotonic() + 60
        while child is None and time.monotonic() < deadline:
            kids = children(parent.pid, b"spawn_main")  # the resource tracker is no spawn_main
            child = kids[0] if kids else None
            time.sleep(0.01)
        assert child is not None
        if when == "serving":
            assert parent.stdout.readline().strip() == "ready"
        else:
            time.sleep(0.3)  # importing and building
        assert running(child)
        parent.kill()
        parent.wait()
        t0 = time.monotonic()
        while running(child) and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        lived = time.monotonic() - t0
        assert lived < 1.0, f"the device process lived {lived:.2f} s after its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        if child is not None and running(child):
            os.kill(child, signal.SIGKILL)


@pytest.mark.parametrize("kw, named", [({"rate_hz": float("inf")}, r"the rate \(Hz\) must be a finite number > 0, got inf"),
                                       ({"rate_hz": float("nan")}, r"the rate \(Hz\) .* got nan"),
                                       ({"bitrate": float("inf")}, r"the bitrate \(bit/s\) .* got inf"),
                                       ({"heartbeat_s": float("nan")}, r"the heartbeat period \(s\) .* got nan"),
                                       ({"ceiling": float("nan")}, r"the ceiling must be in \(0, 1\], got nan")])
def test_the_bus_budget_refuses_non_finite_figures_in_one_line(kw, named):
    """``forcelfd bus-budget --rate-hz inf`` printed an 'inf%' load as if it were a figure; the
    refusal names the figure and its value."""
    from forcelfd.devices.budget import budget

    with pytest.raises(ConfigError, match=named) as info:
        budget(**kw)
    assert "\n" not in str(info.value)
    assert budget()["configurations"]  # the defaults still give their figures
